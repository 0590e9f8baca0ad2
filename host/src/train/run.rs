//! The training loop of `slcf train`.
//!
//! One step = one pair of consecutive frames `(t-1, t)` of a training sequence: frame `t-1`
//! starts from the learned initial hidden state, frame `t` from the warped hidden states of
//! `t-1`; the loss of both frames is back-propagated through both (backprop through time).
//! Loss per frame = class-weighted CE (ignore 255) + sem_scal + geo_scal (MonoScene, weights 1);
//! the step loss is the mean over the two frames plus `consistency * CE(frame t, warped argmax
//! of frame t-1)` in the overlap. AdamW, learning rate multiplied by `lr_decay` every
//! `lr_decay_every` steps.
//!
//! Determinism and exact resume: the pair order and the augmentation of step `s` come from an
//! RNG seeded with `(seed, s)`, so a checkpoint only needs the model, the optimizer state, the
//! step and the seed (stored in `state.json`); resuming reproduces the uninterrupted run.

use std::path::PathBuf;
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Int, Tensor, TensorData};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use super::ckpt::{load_ckpt, save_ckpt, write_log, CkptState};
use super::error::TrainError;
use super::eval::Scores;
use super::fake_quant::FakeQuant;
use super::fast::OpSet;
use super::frame::{Augment, Zoom};
use super::loss::{agreement_kl, class_weights, consistency};
use super::net::{tensor_vec, SlcfNet};
use super::options::TrainOptions;
use super::prepare::{load_sequences, Prepared};
use super::qat::{qat_agreement, refresh_ranges};
use super::schedule::{burn_in_len, lr_at, pair_at, step_rng};
use super::step::{aux_loss, burn_in_state, distill_kl, logits2, pair_loss, PairLoss};
use super::validate::{argmax_labels, baselines, calibrate_empty_bias, validate_labels, ValRecord};

/// The result of a run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainSummary {
    /// `(step, loss)` of every step of this process (and of the resumed history).
    pub losses: Vec<(u64, f64)>,
    /// Validation records.
    pub val: Vec<ValRecord>,
    /// Baselines on the validation frames: `(name, fov, full)`.
    pub baselines: Vec<(String, Scores, Scores)>,
    /// Training steps this process ran (0 for a resume that only calibrates and exports).
    pub steps_run: u64,
    /// Mean wall seconds per training step of this process (0 when `steps_run` is 0).
    pub secs_per_step: f64,
    /// Conv GFLOP per training step (2 frames, forward + backward = 3x forward, 2 flop/MAC).
    pub gflop_per_step: f64,
    /// The exported f32 model.
    pub model: PathBuf,
}

/// Trains a network with `o`; returns the loss history, validation records and timing, and
/// writes `out/log.jsonl`, `out/curve.png`, `out/ckpt/`, `out/model.f32.slcf` and
/// `out/model.f16.slcf`.
pub fn train(o: &TrainOptions) -> Result<TrainSummary, TrainError> {
    o.validate()?;
    super::fast::tune_allocator();
    let device = super::device(o.gpu)?;
    let ad = device.clone().autodiff();
    let cfg = o.config();
    std::fs::create_dir_all(&o.out).map_err(|source| TrainError::Io {
        path: o.out.clone(),
        source,
    })?;

    let mut fake = o
        .qat
        .as_deref()
        .map(|p| FakeQuant::from_int8_file(p, &cfg))
        .transpose()?;
    let teacher = match &o.qat_teacher {
        Some(path) => {
            let (t, file_cfg) = super::export::load_slcf(path, &device)?;
            let mut want = cfg;
            want.precision = file_cfg.precision;
            if file_cfg != want {
                return Err(TrainError::Model {
                    path: path.clone(),
                    why: "the teacher's configuration differs from the one being trained".into(),
                });
            }
            Some(t.with_ops(if o.gpu { OpSet::Burn } else { o.ops }))
        }
        None => None,
    };
    let Prepared {
        train: train_seqs,
        val: val_seqs,
    } = load_sequences(o, &cfg)?;
    let mut pairs = Vec::new();
    for (si, seq) in train_seqs.iter().enumerate() {
        for i in 1..seq.len() {
            if seq[i].frame == seq[i - 1].frame + 1 {
                pairs.push((si, i));
            }
        }
    }
    if pairs.is_empty() {
        return Err(TrainError::NoPairs {
            seqs: o.train.join(","),
        });
    }
    let mut counts = vec![0u64; cfg.classes as usize];
    for f in train_seqs.iter().flatten() {
        for &y in &f.labels_l1 {
            if let Some(c) = counts.get_mut(y as usize) {
                *c += 1;
            }
        }
    }
    let top_class = (1..counts.len()).max_by_key(|&c| counts[c]).unwrap_or(1) as u8;
    let mut class_weight = class_weights(&counts, o.class_weight_power);
    if let Some(w) = class_weight.first_mut() {
        *w *= o.empty_weight;
    }
    let total: u64 = counts.iter().sum::<u64>().max(1);
    let prior: Vec<f32> = counts
        .iter()
        .map(|&n| ((n.max(1) as f64) / total as f64).ln() as f32)
        .collect();

    let mut net = SlcfNet::new_seeded(&cfg, &ad, o.seed).with_cls_bias(&prior, &ad);
    if o.aux2d > 0.0 {
        net = net.with_aux(&cfg, &ad, o.seed);
    }
    let mut optim = AdamWConfig::new()
        .with_weight_decay(o.weight_decay as f32)
        .with_epsilon(1e-8)
        .init();
    let ckpt = o.out.join("ckpt");
    let log = o.out.join("log.jsonl");
    let mut st = CkptState {
        step: 0,
        seed: o.seed,
        config: cfg,
        class_weight: class_weight.clone(),
        losses: vec![],
        val: vec![],
        step_calibrated: None,
    };
    if o.resume && ckpt.join("state.json").exists() {
        let (n, op, s) = load_ckpt(&ckpt, net, optim)?;
        if s.config != cfg {
            return Err(TrainError::Checkpoint {
                path: ckpt,
                why: "it was trained with another configuration".into(),
            });
        }
        net = n;
        optim = op;
        st = s;
    } else {
        let _ = std::fs::remove_file(&log);
        if let Some(path) = &o.init_from {
            let (n, file_cfg) = super::export::load_slcf(path, &ad)?;
            let mut want = cfg;
            want.precision = file_cfg.precision;
            if file_cfg != want {
                return Err(TrainError::Model {
                    path: path.clone(),
                    why: "its configuration differs from the one being trained (--sigma, --init)"
                        .into(),
                });
            }
            net = if o.aux2d > 0.0 {
                n.with_aux(&cfg, &ad, o.seed)
            } else {
                n
            };
            st.step = o.start_step;
            write_log(
                &log,
                &serde_json::json!({"init_from": path, "start_step": o.start_step}),
            )?;
        }
    }
    let class_weight = st.class_weight.clone();
    // The fast ops are CPU kernels: the GPU backend runs burn's own.
    let ops = if o.gpu { OpSet::Burn } else { o.ops };
    let mut net = net.with_ops(ops);

    let base = baselines(&cfg, &val_seqs, top_class)?;
    for (name, fov, full) in &base {
        write_log(
            &log,
            &serde_json::json!({"baseline": name, "fov": fov, "full": full}),
        )?;
    }
    let gflop_per_step = 2.0 * 3.0 * 2.0 * cfg.frame_macs() as f64 / 1e9;
    let bar = if o.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(o.steps)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:30} {pos}/{len} [{elapsed_precise}<{eta_precise}] {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_position(st.step);
    let started = Instant::now();
    let first_step = st.step;
    // Distillation: the teacher's float labels on the validation frames never change.
    let teacher_labels = match &teacher {
        Some(t) if !val_seqs.is_empty() => {
            let ((fov, full), labels) = validate_labels(t, &cfg, &val_seqs, &device)?;
            bar.println(format!(
                "teacher: val FoV IoU {:.2} mIoU {:.2} | full IoU {:.2} mIoU {:.2}",
                100.0 * fov.iou,
                100.0 * fov.miou,
                100.0 * full.iou,
                100.0 * full.miou
            ));
            Some(labels)
        }
        _ => None,
    };
    let do_val = |net: &SlcfNet,
                  st: &mut CkptState,
                  optim: &ModuleOptimizer,
                  fake: Option<&FakeQuant>|
     -> Result<(), TrainError> {
        if let (Some(labels), Some(fq)) = (&teacher_labels, fake) {
            // Distillation: the student's own float labels do not matter, only how its int8
            // simulation agrees with the teacher.
            let p = qat_agreement(&net.valid(), &cfg, &val_seqs, labels, &device, fq).percent();
            bar.println(format!(
                "step {}: fake-quant student vs teacher agreement: all {:.2} % FoV {:.2} % \
                     occupied FoV {:.2} %",
                st.step, p[0], p[1], p[2]
            ));
            write_log(
                &log,
                &serde_json::json!({"step": st.step, "val_qat_agreement": {"all": p[0], "fov": p[1], "occupied_fov": p[2]}, "teacher": true}),
            )?;
        } else if !val_seqs.is_empty() {
            let plain = net.valid();
            let ((fov, full), float) = validate_labels(&plain, &cfg, &val_seqs, &device)?;
            bar.println(format!(
                "step {}: val FoV IoU {:.2} mIoU {:.2} | full IoU {:.2} mIoU {:.2}",
                st.step,
                100.0 * fov.iou,
                100.0 * fov.miou,
                100.0 * full.iou,
                100.0 * full.miou
            ));
            write_log(
                &log,
                &serde_json::json!({"step": st.step, "val_fov": fov, "val_full": full}),
            )?;
            if let Some(fq) = fake {
                let p = qat_agreement(&plain, &cfg, &val_seqs, &float, &device, fq).percent();
                bar.println(format!(
                    "step {}: fake-quant vs float agreement: all {:.2} % FoV {:.2} % \
                         occupied FoV {:.2} %",
                    st.step, p[0], p[1], p[2]
                ));
                write_log(
                    &log,
                    &serde_json::json!({"step": st.step, "val_qat_agreement": {"all": p[0], "fov": p[1], "occupied_fov": p[2]}}),
                )?;
            }
            st.val.push(ValRecord {
                step: st.step,
                fov,
                full,
            });
        }
        save_ckpt(&ckpt, net, optim, st)?;
        super::export::export(
            &net.valid(),
            &cfg,
            slcf_core::config::Precision::F32,
            &o.out.join("model.f32.slcf"),
        )?;
        let v: Vec<(u64, f64, f64)> = st
            .val
            .iter()
            .map(|r| (r.step, r.fov.iou, r.fov.miou))
            .collect();
        super::plot::draw(&o.out.join("curve.png"), &st.losses, &v)
    };
    // QAT: the ranges follow the weights before each validation that reports the agreement.
    let refresh = |fake: Option<FakeQuant>, net: &SlcfNet| match fake {
        Some(_) if !val_seqs.is_empty() => refresh_ranges(o, &cfg, &net.valid()).map(Some),
        f => Ok(f),
    };
    while st.step < o.steps {
        let t0 = Instant::now();
        let step = st.step;
        let (si, i) = pairs[pair_at(o.seed, step, pairs.len())];
        let mut rng = step_rng(o.seed, step);
        let mut aug = if o.flip || o.jitter > 0.0 {
            let mut a = Augment::random(&mut rng, o.jitter);
            a.flip &= o.flip;
            a
        } else {
            Augment::NONE
        };
        // Drawn after the rest (nothing drawn at --zoom 1): runs without zoom keep their
        // random stream.
        let img = cfg.image();
        aug.zoom = Zoom::random(&mut rng, o.zoom, img.w as u32, img.h as u32);
        let seq = &train_seqs[si];
        let (fa, fb) = (&seq[i - 1], &seq[i]);
        let mut aux_value = None;
        let (burned, loss, qat_loss) = if let (Some(teacher), Some(fq)) = (&teacher, &fake) {
            let k = burn_in_len((o.burn_in, o.burn_in_init), &mut rng, seq, i - 1);
            let kl = distill_kl(
                (teacher, &net, fq, o.qat_occupied_weight),
                &cfg,
                seq,
                i,
                k,
                &aug,
                (&device, &ad),
            );
            let v = tensor_vec(kl.clone().into_data())
                .first()
                .map(|&v| v as f64);
            (k, kl.mul_scalar(o.qat_weight), v)
        } else {
            let (burned, start) = burn_in_state(
                (o.burn_in, o.burn_in_init),
                &mut rng,
                &net,
                &cfg,
                seq,
                i - 1,
                &aug,
                &ad,
            );
            let PairLoss {
                loss,
                ta,
                tb,
                oa,
                ob,
                la,
                lb,
                w1,
                start,
            } = pair_loss(&net, &cfg, (fa, fb), &aug, start, &class_weight, &ad);
            let mut loss = loss;
            if o.aux2d > 0.0 {
                let a = aux_loss(&cfg, &oa, fa, &aug, &class_weight, &ad);
                let b = aux_loss(&cfg, &ob, fb, &aug, &class_weight, &ad);
                if let (Some(a), Some(b)) = (a, b) {
                    let l = (a + b).div_scalar(2.0);
                    aux_value = tensor_vec(l.clone().into_data()).first().map(|&v| v as f64);
                    loss = loss + l.mul_scalar(o.aux2d);
                }
            }
            let mut qat_loss = None;
            if let Some(fq) = &fake {
                let qa = net.forward_q(&cfg, &ta, start, Some(fq));
                let qb = net.forward_q(&cfg, &tb, Some((qa.h1.clone(), qa.h2.clone())), Some(fq));
                let kl = (agreement_kl(la.clone(), logits2(&qa.logits))
                    + agreement_kl(lb.clone(), logits2(&qb.logits)))
                .div_scalar(2.0);
                qat_loss = tensor_vec(kl.clone().into_data())
                    .first()
                    .map(|&v| v as f64);
                loss = loss + kl.mul_scalar(o.qat_weight);
            }
            if o.consistency > 0.0 {
                let prev = argmax_labels(&oa.logits.clone().detach());
                let l = w1.len();
                let pseudo: Vec<i64> = w1
                    .iter()
                    .map(|&j| {
                        if j == u32::MAX {
                            0
                        } else {
                            prev[j as usize] as i64
                        }
                    })
                    .collect();
                let overlap: Vec<f32> = w1
                    .iter()
                    .map(|&j| if j == u32::MAX { 0.0 } else { 1.0 })
                    .collect();
                let pseudo = Tensor::<2, Int>::from_data(TensorData::new(pseudo, [1, l]), &ad);
                let overlap = Tensor::<2>::from_data(TensorData::new(overlap, [1, l]), &ad);
                loss = loss + consistency(lb, pseudo, overlap).mul_scalar(o.consistency);
            }
            (burned, loss, qat_loss)
        };
        let value = tensor_vec(loss.clone().into_data())
            .first()
            .copied()
            .unwrap_or(f32::NAN) as f64;
        if value.is_finite() {
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(lr_at(o, step), net, grads);
        } else {
            // A non-finite loss would poison the weights and the optimizer state: skip the
            // update (it is in the log as a non-finite loss).
            bar.println(format!(
                "step {}: non-finite loss, update skipped",
                step + 1
            ));
        }
        st.step += 1;
        st.losses.push((st.step, value));
        let dt = t0.elapsed().as_secs_f64();
        write_log(
            &log,
            &serde_json::json!({"step": st.step, "loss": value, "lr": lr_at(o, step), "secs": dt, "pair": [fb.seq, fb.frame], "burn_in": burned, "qat_kl": qat_loss, "aux2d": aux_value}),
        )?;
        bar.set_position(st.step);
        bar.set_message(format!(
            "loss {value:.4} | {dt:.2} s/step | {:.1} GFLOP/s",
            gflop_per_step / dt
        ));
        if o.val_every > 0 && st.step.is_multiple_of(o.val_every) && st.step < o.steps {
            fake = refresh(fake, &net)?;
            do_val(&net, &mut st, &optim, fake.as_ref())?;
        }
        if o.max_secs
            .is_some_and(|m| started.elapsed().as_secs_f64() >= m)
        {
            bar.println(format!("time budget reached after step {}", st.step));
            break;
        }
    }
    fake = refresh(fake, &net)?;
    do_val(&net, &mut st, &optim, fake.as_ref())?;
    if o.calibrate_empty {
        let b = calibrate_empty_bias(&net.valid(), &cfg, &train_seqs, &device);
        let mut bias = tensor_vec(net.cls.bias.val().into_data());
        if let Some(b0) = bias.first_mut() {
            *b0 += b;
        }
        net = net.with_cls_bias(&bias, &ad);
        bar.println(format!(
            "calibrated the empty-class bias by {b:+.2} on the training frames"
        ));
        write_log(
            &log,
            &serde_json::json!({"step": st.step, "calibrate_empty": b}),
        )?;
        st.step_calibrated = Some(b);
        do_val(&net, &mut st, &optim, fake.as_ref())?;
    }
    bar.finish();
    let done = st.step - first_step;
    let secs_per_step = if done > 0 {
        started.elapsed().as_secs_f64() / done as f64
    } else {
        0.0
    };
    let plain = net.valid();
    let model = o.out.join("model.f32.slcf");
    super::export::export(&plain, &cfg, slcf_core::config::Precision::F32, &model)?;
    super::export::export(
        &plain,
        &cfg,
        slcf_core::config::Precision::F16,
        &o.out.join("model.f16.slcf"),
    )?;
    let summary = TrainSummary {
        losses: st.losses.clone(),
        val: st.val.clone(),
        baselines: base,
        steps_run: done,
        secs_per_step,
        gflop_per_step,
        model,
    };
    let js = serde_json::to_vec_pretty(&summary).map_err(|e| TrainError::Checkpoint {
        path: o.out.clone(),
        why: e.to_string(),
    })?;
    std::fs::write(o.out.join("summary.json"), js).map_err(|source| TrainError::Io {
        path: o.out.join("summary.json"),
        source,
    })?;
    Ok(summary)
}
