//! The schedule of a run: learning rate per step, the pair of each step, its RNG and its
//! burn-in length. Pure functions of the seed and the step, which is what makes a resumed run
//! equal to an uninterrupted one.

use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};

use super::frame::PreparedFrame;
use super::options::TrainOptions;

/// Learning rate at `step` under step decay.
pub fn lr_at(o: &TrainOptions, step: u64) -> f64 {
    match step.checked_div(o.lr_decay_every) {
        Some(k) => o.lr * o.lr_decay.powi(k.min(i32::MAX as u64) as i32),
        None => o.lr,
    }
}

pub(crate) fn step_rng(seed: u64, step: u64) -> StdRng {
    StdRng::seed_from_u64(
        seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ step.wrapping_add(1).wrapping_mul(0xD1B5_4A32_D192_ED69),
    )
}

/// The pair (index into the pair list) trained at `step`: a fresh permutation every epoch.
pub(crate) fn pair_at(seed: u64, step: u64, n: usize) -> usize {
    let epoch = step / n as u64;
    let mut perm: Vec<usize> = (0..n).collect();
    let mut rng =
        StdRng::seed_from_u64(seed ^ 0x5EED_0000 ^ epoch.wrapping_mul(0x2545_F491_4F6C_DD1D));
    perm.shuffle(&mut rng);
    perm[(step % n as u64) as usize]
}

/// The burn-in length `k` of one step (see [`burn_in_state`]): drawn from `rng` (nothing drawn
/// when `burn_in` is 0), shortened to the consecutive frames before `first`.
pub(crate) fn burn_in_len(
    (burn_in, init_share): (usize, f32),
    rng: &mut StdRng,
    seq: &[PreparedFrame],
    first: usize,
) -> usize {
    if burn_in == 0 {
        return 0;
    }
    let mut k = if init_share > 0.0 {
        if rng.gen::<f32>() < init_share || first == 0 {
            0
        } else {
            rng.gen_range(1..=burn_in.min(first))
        }
    } else {
        rng.gen_range(0..=burn_in.min(first))
    };
    // Only a run of consecutive frames carries a state.
    while k > 0 && (first - k..first).any(|j| seq[j + 1].frame != seq[j].frame + 1) {
        k -= 1;
    }
    k
}
