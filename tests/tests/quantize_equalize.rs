//! Cross-layer equalization (host/src/quantize/equalize.rs) on the shipped model and real
//! frames: the equalized float model computes the same function (every equalized activation
//! is the original times its channel's factor, the labels are the same), the factors do
//! equalize (the per-channel range spread shrinks as the module says), and bad strengths or an
//! int8 model are clear errors.

use slcf_core::graph::{ActView, Engine, Probe};
use slcf_core::model::quant::ActId;
use slcf_core::model::ModelFile;
use slcf_core::plan::arena_len;
use slcf_host::frames::SequenceInputs;
use slcf_host::kitti::Dataset;
use slcf_host::model_io::{load_aligned, AlignedModelBytes};
use slcf_host::quantize::equalize::{self, ChannelProbe, EqualizeError, GroupGains, MAX_GAIN};
use slcf_host::quantize::run_calibration;

/// Every f32 activation of a frame, in report order.
#[derive(Default)]
struct Record(Vec<(ActId, Vec<f32>)>);

impl Probe for Record {
    fn act(&mut self, id: ActId, view: ActView<'_>) {
        if let ActView::F32(v) = view {
            self.0.push((id, v.to_vec()));
        }
    }
}

/// Per-channel statistics of `model` on the first `n` frames of sequence 00.
fn probe_on(model: &ModelFile<'_>, data: &Dataset, n: usize) -> ChannelProbe {
    let mut probe = ChannelProbe::new(model.config());
    run_calibration(
        model,
        data,
        &["00".to_string()],
        Some(n),
        &mut probe,
        |_, _| {},
    )
    .unwrap();
    probe
}

/// Labels and activations of the first `n` frames of `seq`, state carried.
fn run(m: &ModelFile<'_>, data: &Dataset, seq: &str, n: usize) -> Vec<(Vec<u8>, Record)> {
    let s = SequenceInputs::open(data, seq).unwrap();
    let mut arena = vec![0u8; arena_len(m.config())];
    let mut e = Engine::new(m, &mut arena, &s.camera).unwrap();
    s.frames
        .iter()
        .take(n)
        .enumerate()
        .map(|(i, &f)| {
            let fd = s.load(m.config(), f).unwrap();
            let mut r = Record::default();
            let labels = e.step_probed(&fd.inputs(i == 0), &mut r).unwrap().to_vec();
            (labels, r)
        })
        .collect()
}

/// The factor of each channel of the activation reported `nth` among the `id` reports of a
/// frame (h1 / h2: the add output comes first, then the new state), `None` if not equalized.
fn gains_of(g: &[GroupGains], id: ActId, nth: usize) -> Option<&[f32]> {
    let name = match (id, nth) {
        (ActId::C0, _) => "c0",
        (ActId::C1, _) => "c1",
        (ActId::C2, _) => "c2",
        (ActId::C3, _) => "c3",
        (ActId::Lat | ActId::Gdp, _) => "lat+gdp",
        (ActId::E1 | ActId::U2, _) | (ActId::H1, 0) => "e1+u2+add1",
        (ActId::D1, _) => "d1",
        (ActId::E2 | ActId::U3, _) | (ActId::H2, 0) => "e2+u3+add2",
        (ActId::D2, _) => "d2",
        (ActId::E3, _) => "e3",
        (ActId::H2, _) => "h2",
        (ActId::H1, _) => "h1",
        (ActId::Hd, _) => "hd",
        _ => return None,
    };
    g.iter()
        .find(|x| x.name == name)
        .map(|x| x.gains.as_slice())
}

/// The equalized model `eq` computes `model`'s function on the first `n` frames of seq 09:
/// every equalized activation is the original times its channel's factor, and the labels
/// agree (a float near-tie may flip a handful of voxels).
fn assert_same_function(
    model: &ModelFile<'_>,
    eq: &ModelFile<'_>,
    gains: &[GroupGains],
    data: &Dataset,
    n: usize,
) {
    let (a, b) = (run(model, data, "09", n), run(eq, data, "09", n));
    for ((la, ra), (lb, rb)) in a.iter().zip(&b) {
        let same = la.iter().zip(lb).filter(|(x, y)| x == y).count();
        assert!(
            same as f64 >= 0.9999 * la.len() as f64,
            "labels: {same} of {} agree",
            la.len()
        );
        assert_eq!(ra.0.len(), rb.0.len());
        let mut nth = std::collections::HashMap::new();
        for ((ida, va), (idb, vb)) in ra.0.iter().zip(&rb.0) {
            assert_eq!(ida, idb);
            let k = nth.entry(*ida as u8).or_insert(0usize);
            let g = gains_of(gains, *ida, *k % 2);
            *k += 1;
            let Some(g) = g else { continue };
            assert_eq!(va.len() % g.len(), 0, "{}", ida.name());
            let plane = va.len() / g.len();
            let (mut err, mut norm) = (0f64, 0f64);
            for (i, (x, y)) in va.iter().zip(vb).enumerate() {
                let want = f64::from(*x) * f64::from(g[i / plane]);
                err += (want - f64::from(*y)).powi(2);
                norm += want * want;
            }
            assert!(
                err <= 1e-8 * norm.max(1e-30),
                "{}: relative error {:.3e}",
                ida.name(),
                (err / norm).sqrt()
            );
        }
    }
}

#[test]
fn equalized_model_computes_the_same_function_with_equalized_channels() {
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let path = slcf_tests::shipped_model("slcf-s.f32.slcf");
    let bytes = load_aligned(&path).unwrap();
    let model = ModelFile::parse(bytes.as_bytes()).unwrap();
    let cfg = *model.config();
    let data = Dataset::open(&root).unwrap();

    let probe = probe_on(&model, &data, 2);
    let gains = equalize::gains(&cfg, &probe, 1.0, MAX_GAIN).unwrap();
    assert_eq!(gains.len(), 13);
    let moved = gains
        .iter()
        .flat_map(|g| &g.gains)
        .filter(|&&x| x > 1.01)
        .count();
    assert!(moved > 20, "only {moved} channels moved");
    assert!(gains
        .iter()
        .flat_map(|g| &g.gains)
        .all(|&x| (1.0..=MAX_GAIN).contains(&x)));

    let eq_bytes = AlignedModelBytes::from_slice(&equalize::apply(&model, &gains).unwrap());
    let eq = ModelFile::parse(eq_bytes.as_bytes()).unwrap();

    assert_same_function(&model, &eq, &gains, &data, 2);

    // The factors equalize: with beta = 1 every live channel now reaches the widest one, or
    // moved by MAX_GAIN.
    let probe2 = probe_on(&eq, &data, 2);
    let after = equalize::gains(&cfg, &probe2, 1.0, MAX_GAIN).unwrap();
    for (g0, g1) in gains.iter().zip(&after) {
        let want = (g0.spread / MAX_GAIN).max(1.0) * 1.01;
        assert!(
            g1.spread <= want,
            "{}: spread {:.2} -> {:.2}",
            g0.name,
            g0.spread,
            g1.spread
        );
    }
    assert!(gains.iter().any(|g| g.spread > 2.0), "nothing to equalize");
}

#[test]
fn bad_strength_and_int8_models_are_errors() {
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models");
    let bytes = load_aligned(&dir.join("slcf-s.f32.slcf")).unwrap();
    let model = ModelFile::parse(bytes.as_bytes()).unwrap();
    let cfg = *model.config();
    let data = Dataset::open(&root).unwrap();
    let probe = probe_on(&model, &data, 1);
    for beta in [0.0, -0.5, 1.5, f32::NAN] {
        assert!(
            matches!(
                equalize::gains(&cfg, &probe, beta, MAX_GAIN),
                Err(EqualizeError::Beta(_))
            ),
            "beta {beta}"
        );
    }
    for g in [0.5, f32::INFINITY, f32::NAN] {
        assert!(matches!(
            equalize::gains(&cfg, &probe, 0.5, g),
            Err(EqualizeError::MaxGain(_))
        ));
    }
    let gains = equalize::gains(&cfg, &probe, 0.5, MAX_GAIN).unwrap();
    let q = load_aligned(&dir.join("slcf-s.int8.slcf")).unwrap();
    let qm = ModelFile::parse(q.as_bytes()).unwrap();
    assert!(matches!(
        equalize::apply(&qm, &gains),
        Err(EqualizeError::NotFloat(_))
    ));
    // A probe that saw nothing cannot choose factors.
    let empty = ChannelProbe::new(&cfg);
    assert!(matches!(
        equalize::gains(&cfg, &empty, 0.5, MAX_GAIN),
        Err(EqualizeError::Unobserved(_))
    ));
}

#[test]
fn equalization_follows_the_configuration() {
    // SLCF-T (the M7's configuration: other channels, grids and image size), random weights.
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let bytes = AlignedModelBytes::from_slice(
        &slcf_host::synth::random_f32_model(&slcf_core::config::SLCF_T, 11).unwrap(),
    );
    let model = ModelFile::parse(bytes.as_bytes()).unwrap();
    let cfg = *model.config();
    let data = Dataset::open(&root).unwrap();
    let probe = probe_on(&model, &data, 2);
    let gains = equalize::gains(&cfg, &probe, 1.0, MAX_GAIN).unwrap();
    for g in &gains {
        assert!(!g.gains.is_empty(), "{}", g.name);
    }
    assert!(gains.iter().flat_map(|g| &g.gains).any(|&x| x > 1.01));
    let eq_bytes = AlignedModelBytes::from_slice(&equalize::apply(&model, &gains).unwrap());
    let eq = ModelFile::parse(eq_bytes.as_bytes()).unwrap();
    assert_same_function(&model, &eq, &gains, &data, 2);
}
