//! The training loss of one frame in one pass, with its gradient written out by hand: the
//! class-weighted cross-entropy (ignore label 255) plus MonoScene's `sem_scal` and `geo_scal`
//! — the same function as `train::loss::{weighted_ce, sem_scal, geo_scal}` summed, which are
//! its reference (docs/training.md, "Fast ops").
//!
//! The forward computes the class probabilities once and keeps them with the few sums the
//! losses are made of (per class: `sum p t`, `sum p`; for `geo_scal`: the soft intersection,
//! the soft non-empty count and the soft empty-and-empty count); the backward turns the
//! gradient of each loss with respect to those sums into a gradient per probability and takes
//! it through the softmax: `dz = p (g - sum_c p g)`, plus the cross-entropy's
//! `w (p - onehot) / sum w`. Sums are accumulated in f64.
//!
//! Clamps follow burn's (`x.clamp(lo, hi)` passes the gradient where `lo <= x <= hi`).

use rayon::prelude::*;

/// Smallest value fed to `-ln`, as in `train::loss`.
const EPS: f64 = 1e-6;

/// Voxels per parallel chunk.
const CHUNK: usize = 4096;

/// The targets of one frame: labels at L1 (`0..classes`, anything else unknown) and the
/// cross-entropy's class weights (`classes` long).
#[derive(Clone, Debug)]
pub struct LossTargets {
    /// One label per voxel; values `>= classes` (255) are unknown and carry no loss.
    pub labels: Vec<u8>,
    /// Cross-entropy weight per class.
    pub class_weight: Vec<f32>,
}

impl LossTargets {
    /// Number of classes.
    pub fn classes(&self) -> usize {
        self.class_weight.len()
    }
}

/// The loss of one frame and the sums its gradient needs.
#[derive(Clone, Debug, Default)]
pub struct LossForward {
    /// `ce + sem + geo`.
    pub total: f32,
    /// Weighted cross-entropy.
    pub ce: f64,
    /// `sem_scal`.
    pub sem: f64,
    /// `geo_scal`.
    pub geo: f64,
    /// Softmax probabilities `[C][L]`.
    pub p: Vec<f32>,
    /// Gradient of the loss with respect to `p[c][i]` through `sem_scal` and `geo_scal`,
    /// as `a[c] * onehot + b[c]` on known voxels (`a`, `b` per class; `geo` adds to class
    /// 0), and the cross-entropy's `1 / sum w`.
    coef: Coef,
}

#[derive(Clone, Debug, Default)]
struct Coef {
    a: Vec<f64>,
    b: Vec<f64>,
    inv_w: f64,
}

/// Partial sums of one chunk.
#[derive(Clone, Debug)]
struct Sums {
    nom: Vec<f64>,
    sum_p: Vec<f64>,
    count: Vec<f64>,
    ce_num: f64,
    ce_den: f64,
    // geo: sum (1 - p0) k tn, sum (1 - p0) k, sum p0 k te
    inter: f64,
    nonempty: f64,
    empty_hit: f64,
}

impl Sums {
    fn new(c: usize) -> Sums {
        Sums {
            nom: vec![0.0; c],
            sum_p: vec![0.0; c],
            count: vec![0.0; c],
            ce_num: 0.0,
            ce_den: 0.0,
            inter: 0.0,
            nonempty: 0.0,
            empty_hit: 0.0,
        }
    }

    fn add(mut self, o: Sums) -> Sums {
        for (a, b) in self.nom.iter_mut().zip(&o.nom) {
            *a += b;
        }
        for (a, b) in self.sum_p.iter_mut().zip(&o.sum_p) {
            *a += b;
        }
        for (a, b) in self.count.iter_mut().zip(&o.count) {
            *a += b;
        }
        self.ce_num += o.ce_num;
        self.ce_den += o.ce_den;
        self.inter += o.inter;
        self.nonempty += o.nonempty;
        self.empty_hit += o.empty_hit;
        self
    }
}

/// `-ln(clamp(x, EPS, 1))` and its derivative (0 where the clamp cuts).
fn neg_ln(x: f64) -> (f64, f64) {
    let v = -x.clamp(EPS, 1.0).ln();
    let d = if (EPS..=1.0).contains(&x) {
        -1.0 / x
    } else {
        0.0
    };
    (v, d)
}

/// `sum_i v[i] m[i]` (`m` a 0/1 mask): 8 f32 lanes, added in f64 (fixed order).
fn masked_sum(v: &[f32], m: &[f32]) -> f64 {
    let mut lanes = [0f32; 8];
    let (vc, mc) = (v.chunks_exact(8), m.chunks_exact(8));
    let tail: f32 = vc
        .remainder()
        .iter()
        .zip(mc.remainder())
        .map(|(a, b)| a * b)
        .sum();
    for (a, b) in vc.zip(mc) {
        for l in 0..8 {
            lanes[l] += a[l] * b[l];
        }
    }
    lanes.iter().map(|&l| l as f64).sum::<f64>() + tail as f64
}

/// The loss of `logits` (`[C][L]`, class-major as burn's `[C, L]`) against `t`.
pub fn forward(logits: &[f32], t: &LossTargets) -> LossForward {
    let c = t.classes();
    let l = t.labels.len();
    if c == 0 || l == 0 || logits.len() != c * l {
        return LossForward {
            total: f32::NAN,
            ..Default::default()
        };
    }
    let mut p = vec![0f32; c * l];
    // Softmax per voxel, chunk by chunk; chunk `j` owns columns `j*CHUNK ..`: written through
    // per-class chunk slices so that chunks run in parallel.
    let mut per_chunk: Vec<Vec<&mut [f32]>> = (0..l.div_ceil(CHUNK)).map(|_| Vec::new()).collect();
    for row in p.chunks_mut(l) {
        for (j, ch) in row.chunks_mut(CHUNK).enumerate() {
            per_chunk[j].push(ch);
        }
    }
    let sums = per_chunk
        .into_par_iter()
        .enumerate()
        .map(|(j, mut rows)| {
            let i0 = j * CHUNK;
            let n = CHUNK.min(l - i0);
            let mut s = Sums::new(c);
            let mut m = vec![f32::NEG_INFINITY; n];
            for k in 0..c {
                for (m, &z) in m.iter_mut().zip(&logits[k * l + i0..k * l + i0 + n]) {
                    *m = m.max(z);
                }
            }
            let mut den = vec![0f32; n];
            for (k, row) in rows.iter_mut().enumerate() {
                let z = &logits[k * l + i0..k * l + i0 + n];
                for ((e, &z), (&m, d)) in row.iter_mut().zip(z).zip(m.iter().zip(den.iter_mut())) {
                    *e = (z - m).exp();
                    *d += *e;
                }
            }
            for row in rows.iter_mut() {
                for (e, &d) in row.iter_mut().zip(&den) {
                    *e /= d;
                }
            }
            for (ii, &y) in t.labels[i0..i0 + n].iter().enumerate() {
                let y = y as usize;
                if y >= c {
                    continue;
                }
                let w = t.class_weight[y] as f64;
                let py = rows[y][ii] as f64;
                // log p_y = z_y - m - ln den
                let logp = (logits[y * l + i0 + ii] - m[ii]) as f64 - (den[ii] as f64).ln();
                s.ce_num -= w * logp;
                s.ce_den += w;
                s.count[y] += 1.0;
                s.nom[y] += py;
                let p0 = rows[0][ii] as f64;
                if y != 0 {
                    s.inter += 1.0 - p0;
                } else {
                    s.empty_hit += p0;
                }
                s.nonempty += 1.0 - p0;
            }
            // sum_p per class over the known voxels, row by row (8 f32 lanes, then f64).
            let known: Vec<f32> = t.labels[i0..i0 + n]
                .iter()
                .map(|&y| if (y as usize) < c { 1.0 } else { 0.0 })
                .collect();
            for (k, row) in rows.iter().enumerate() {
                s.sum_p[k] += masked_sum(row, &known);
            }
            s
        })
        .collect::<Vec<Sums>>()
        .into_iter()
        // Summed in chunk order: the loss does not depend on rayon's scheduling.
        .fold(Sums::new(c), Sums::add);

    // Cross-entropy.
    let wsum = sums.ce_den.max(EPS);
    let ce = sums.ce_num / wsum;
    // sem_scal.
    let known: f64 = sums.count.iter().sum();
    let present: Vec<bool> = sums.count.iter().map(|&n| n > 0.0).collect();
    let n_present = present.iter().filter(|&&b| b).count().max(1) as f64;
    let mut a = vec![0f64; c];
    let mut b = vec![0f64; c];
    let mut sem = 0.0;
    for k in 0..c {
        if !present[k] {
            continue;
        }
        let (nom, sp, cnt) = (sums.nom[k], sums.sum_p[k], sums.count[k]);
        let neg = known - cnt;
        let sp_c = sp.max(EPS);
        let (lp, dp) = neg_ln(nom / sp_c);
        let (lr, dr) = neg_ln(nom / cnt.max(1.0));
        let (ls, ds) = neg_ln((neg - sp + nom) / neg.max(1.0));
        let has_neg = neg > 0.0;
        sem += lp + lr + if has_neg { ls } else { 0.0 };
        let s = 1.0 / n_present;
        let d_sp_clamp = if sp >= EPS { 1.0 } else { 0.0 };
        // d/d nom and d/d sum_p of this class's terms.
        let mut g_nom = dp / sp_c + dr / cnt.max(1.0);
        let mut g_sp = dp * (-nom / (sp_c * sp_c)) * d_sp_clamp;
        if has_neg {
            g_nom += ds / neg.max(1.0);
            g_sp -= ds / neg.max(1.0);
        }
        a[k] = s * g_nom;
        b[k] = s * g_sp;
    }
    sem /= n_present;
    // geo_scal: nonempty_i = 1 - p0 on known voxels, target non-empty where y != 0.
    let n_ne = known - sums.count.first().copied().unwrap_or(0.0);
    let n_e = known - n_ne;
    let ne_c = sums.nonempty.max(EPS);
    let (lp, dp) = neg_ln(sums.inter / ne_c);
    let (lr, dr) = neg_ln(sums.inter / n_ne.max(1.0));
    let (ls, ds) = neg_ln(sums.empty_hit / n_e.max(1.0));
    let geo = lp + lr + ls;
    let d_inter = dp / ne_c + dr / n_ne.max(1.0);
    let d_ne = dp * (-sums.inter / (ne_c * ne_c)) * if sums.nonempty >= EPS { 1.0 } else { 0.0 };
    let d_hit = ds / n_e.max(1.0);
    // d/dp0 on a known voxel: -(d_inter [y != 0] + d_ne) + d_hit [y == 0]. As a*onehot + b on
    // class 0: y == 0 gets b0 + a0 = -d_ne + d_hit, y != 0 gets b0 = -(d_inter + d_ne).
    if c > 0 {
        b[0] += -(d_inter + d_ne);
        a[0] += (-d_ne + d_hit) - (-(d_inter + d_ne));
    }
    LossForward {
        total: (ce + sem + geo) as f32,
        ce,
        sem,
        geo,
        p,
        coef: Coef {
            a,
            b,
            inv_w: 1.0 / wsum,
        },
    }
}

/// The gradient of `scale * loss` with respect to the logits, `[C][L]`.
pub fn backward(f: &LossForward, t: &LossTargets, scale: f32) -> Vec<f32> {
    let c = t.classes();
    let l = t.labels.len();
    let mut dz = vec![0f32; c * l];
    if f.p.len() != c * l {
        return dz;
    }
    let mut per_chunk: Vec<Vec<&mut [f32]>> = (0..l.div_ceil(CHUNK)).map(|_| Vec::new()).collect();
    for row in dz.chunks_mut(l) {
        for (j, ch) in row.chunks_mut(CHUNK).enumerate() {
            per_chunk[j].push(ch);
        }
    }
    let (a, b, inv_w) = (&f.coef.a, &f.coef.b, f.coef.inv_w);
    let p = &f.p;
    let scale32 = scale;
    per_chunk
        .into_par_iter()
        .enumerate()
        .for_each(|(j, mut rows)| {
            let i0 = j * CHUNK;
            let n = CHUNK.min(l - i0);
            let labels = &t.labels[i0..i0 + n];
            let prow = |k: usize| &p[k * l + i0..k * l + i0 + n];
            // g_k = dL/dp_k = b_k + a_k [k == y]; dz_k = p_k (g_k - sum p g) + w (p_k -
            // onehot): row by row, `b` for every class, then the label's `a` and onehot.
            let mut pg = vec![0f32; n];
            for (k, &bk) in b.iter().enumerate().take(c) {
                let bk = bk as f32;
                for (g, &pk) in pg.iter_mut().zip(prow(k)) {
                    *g += pk * bk;
                }
            }
            // Per voxel: the cross-entropy weight (0 where unknown) and the known mask.
            let mut wv = vec![0f32; n];
            let mut known = vec![0f32; n];
            for (ii, &y) in labels.iter().enumerate() {
                let y = y as usize;
                if y < c {
                    pg[ii] += p[y * l + i0 + ii] * a[y] as f32;
                    wv[ii] = (t.class_weight[y] as f64 * inv_w) as f32;
                    known[ii] = 1.0;
                }
            }
            for (k, row) in rows.iter_mut().enumerate() {
                let bk = b[k] as f32;
                for ((d, &pk), ((&g, &w), &kn)) in row
                    .iter_mut()
                    .zip(prow(k))
                    .zip(pg.iter().zip(&wv).zip(&known))
                {
                    *d = kn * scale32 * (pk * (bk - g) + w * pk);
                }
            }
            for (ii, &y) in labels.iter().enumerate() {
                let y = y as usize;
                if let Some(row) = rows.get_mut(y) {
                    let py = p[y * l + i0 + ii];
                    row[ii] += scale32 * (py * a[y] as f32 - wv[ii]);
                }
            }
        });
    dz
}
