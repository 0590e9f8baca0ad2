//! The memory plan: every buffer of the engine carved out of one caller-provided arena.
//!
//! The buffer list, the per-frame schedule and the element sizes are those of
//! `docs/contracts.md` ("Engine schedule and arena buffers"). The plan is a pure `const fn` of
//! the [`Config`], so a firmware can size a static arena at compile time:
//!
//! ```
//! use slcf_core::{config::SLCF_T, plan::arena_len};
//! const ARENA: usize = arena_len(&SLCF_T);
//! static mut _BUF: [u8; ARENA] = [0; ARENA];
//! ```
//!
//! # Design decisions
//!
//! - **Lifetimes are inclusive step intervals** `[first, last]` over the [`Step`] schedule: a
//!   buffer is live from the step that writes it to the last step that reads it. Persistent
//!   buffers (hidden states, the voxel tables, the labels) span every step, because they live
//!   across frames. A step's scratch (`DepthTmp`) lives for that step only. Two buffers may share
//!   bytes only when their intervals are disjoint; the in-place adds (`E2 += up2(U3)`,
//!   `E1 += up2(U2)`) are not separate buffers at all.
//! - **Offsets by greedy-by-size** (as TFLite's arena planner): buffers sorted by size
//!   (largest first, ties by [`BufId`] order), each placed at the lowest 64-byte aligned offset that
//!   does not intersect a placed buffer with an intersecting lifetime. Deterministic, `O(n^3)`
//!   for the 29 buffers, cheap in const evaluation. [`Plan::peak_live`] (the largest sum of live
//!   sizes at one step) is the lower bound any placement needs; the budget report prints both.
//! - **64 bytes of slack** ([`ARENA_ALIGN`]) are included in [`arena_len`], so the engine can
//!   align any caller arena start to 64 itself (`graph::arena::align64`) and the offsets stay valid.
//! - **No panic, no overflow.** Sizes use saturating arithmetic; a configuration whose grid
//!   scale or image divisor is invalid, or whose arena does not fit `usize`, yields
//!   [`Plan::error`] and `arena_len == usize::MAX`, which no arena can satisfy (the engine's
//!   `ArenaTooSmall` check then fails safely).

use core::ops::Range;

use crate::config::{Config, Precision, LAYERS};

/// Alignment of the arena start and of every buffer offset, in bytes (also the slack included in
/// [`arena_len`]).
pub const ARENA_ALIGN: usize = 64;

/// Bytes per stored activation element: 1 for int8; 4 for f32 and for f16 (the f16 engine
/// computes and stores activations in f32, rounded to f16 precision).
pub const fn elem_size(p: Precision) -> usize {
    match p {
        Precision::Int8 => 1,
        Precision::F32 | Precision::F16 => 4,
    }
}

/// One step of the per-frame schedule, in execution order (`docs/contracts.md`). What each step
/// computes, from which buffers into which, is the engine's stage list
/// [`graph::stages::FRAME`](crate::graph::stages::FRAME), whose tests check it against this
/// schedule and the buffers' lifetimes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
#[repr(u8)]
pub enum Step {
    /// Image conversion into `Img`.
    Prep = 0,
    /// Depth completion into `Depth` (scratch `DepthTmp`).
    Depth,
    /// Encoder conv c0.
    C0,
    /// Encoder conv c1.
    C1,
    /// Encoder conv c2.
    C2,
    /// Encoder conv c3.
    C3,
    /// Lateral 1x1 on C1.
    Lat1,
    /// Lateral 1x1 on C2.
    Lat2,
    /// Lateral 1x1 on C3.
    Lat3,
    /// Gaussian depth projection into `G`.
    Gdp,
    /// 3D conv e1.
    E1,
    /// 3D conv d1.
    D1,
    /// 3D conv e2.
    E2,
    /// 3D conv d2.
    D2,
    /// 3D conv e3.
    E3,
    /// 3D conv u3.
    U3,
    /// `E2 += up2(U3)` in place.
    Add2,
    /// Warp map W2 from the pose.
    Warp2,
    /// Fusion f2: new h2.
    F2,
    /// 3D conv u2 on the new h2.
    U2,
    /// `E1 += up2(U2)` in place.
    Add1,
    /// Warp map W1 from the pose.
    Warp1,
    /// Fusion f1: new h1.
    F1,
    /// 3D head conv.
    Hd,
    /// Class conv with fused argmax into `Labels`.
    Cls,
}

/// Number of steps per frame.
pub const NUM_STEPS: usize = 25;

impl Step {
    /// The last step of a frame.
    pub const LAST: Step = Step::Cls;

    /// Position in the schedule.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Lowercase name for reports ("prep", "gdp", "add2", ...).
    pub const fn name(self) -> &'static str {
        match self {
            Step::Prep => "prep",
            Step::Depth => "depth",
            Step::C0 => "c0",
            Step::C1 => "c1",
            Step::C2 => "c2",
            Step::C3 => "c3",
            Step::Lat1 => "lat1",
            Step::Lat2 => "lat2",
            Step::Lat3 => "lat3",
            Step::Gdp => "gdp",
            Step::E1 => "e1",
            Step::D1 => "d1",
            Step::E2 => "e2",
            Step::D2 => "d2",
            Step::E3 => "e3",
            Step::U3 => "u3",
            Step::Add2 => "add2",
            Step::Warp2 => "warp2",
            Step::F2 => "f2",
            Step::U2 => "u2",
            Step::Add1 => "add1",
            Step::Warp1 => "warp1",
            Step::F1 => "f1",
            Step::Hd => "hd",
            Step::Cls => "cls",
        }
    }
}

/// Every buffer of the arena.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
#[repr(u8)]
pub enum BufId {
    /// h1 double buffer, slot a (persistent).
    H1a = 0,
    /// h1 double buffer, slot b (persistent).
    H1b,
    /// h2 double buffer, slot a (persistent).
    H2a,
    /// h2 double buffer, slot b (persistent).
    H2b,
    /// Voxel-to-pixel table of L1, u32 per voxel (persistent).
    VoxPix,
    /// Voxel-depth table of L1, u16 per voxel (persistent).
    VoxDepth,
    /// u8 labels of the last frame at L1 (persistent).
    Labels,
    /// F16 only: f16 weights widened to f32 for the layer being run (live the whole frame;
    /// empty in int8 and f32 plans).
    WScratch,
    /// Network input image, 3 planes.
    Img,
    /// Dense depth prior, u16 per pixel.
    Depth,
    /// Scratch of the depth completion, u16 per pixel.
    DepthTmp,
    /// Output of c0.
    C0,
    /// Output of c1.
    C1,
    /// Output of c2.
    C2,
    /// Output of c3.
    C3,
    /// Output of lat1.
    Lat1,
    /// Output of lat2.
    Lat2,
    /// Output of lat3.
    Lat3,
    /// GDP output at L1.
    G,
    /// Output of e1; `add1` result in place.
    E1,
    /// Output of d1.
    D1,
    /// Output of e2; `add2` result in place.
    E2,
    /// Output of d2.
    D2,
    /// Output of e3.
    E3,
    /// Output of u3 (at L3, upsampled on the fly).
    U3,
    /// Warp map of L2, u32 per voxel.
    W2,
    /// Output of u2 (at L2, upsampled on the fly).
    U2,
    /// Warp map of L1, u32 per voxel.
    W1,
    /// Output of hd.
    Hd,
}

/// Number of buffers.
pub const NUM_BUFS: usize = 29;

/// All buffers in [`BufId`] order.
pub const BUFS: [BufId; NUM_BUFS] = [
    BufId::H1a,
    BufId::H1b,
    BufId::H2a,
    BufId::H2b,
    BufId::VoxPix,
    BufId::VoxDepth,
    BufId::Labels,
    BufId::WScratch,
    BufId::Img,
    BufId::Depth,
    BufId::DepthTmp,
    BufId::C0,
    BufId::C1,
    BufId::C2,
    BufId::C3,
    BufId::Lat1,
    BufId::Lat2,
    BufId::Lat3,
    BufId::G,
    BufId::E1,
    BufId::D1,
    BufId::E2,
    BufId::D2,
    BufId::E3,
    BufId::U3,
    BufId::W2,
    BufId::U2,
    BufId::W1,
    BufId::Hd,
];

impl BufId {
    /// Index in [`BUFS`] and [`Plan::buffers`].
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Name as in `docs/contracts.md` ("H1a", "VoxPix", "E2", ...).
    pub const fn name(self) -> &'static str {
        match self {
            BufId::H1a => "H1a",
            BufId::H1b => "H1b",
            BufId::H2a => "H2a",
            BufId::H2b => "H2b",
            BufId::VoxPix => "VoxPix",
            BufId::VoxDepth => "VoxDepth",
            BufId::Labels => "Labels",
            BufId::WScratch => "WScratch",
            BufId::Img => "Img",
            BufId::Depth => "Depth",
            BufId::DepthTmp => "DepthTmp",
            BufId::C0 => "C0",
            BufId::C1 => "C1",
            BufId::C2 => "C2",
            BufId::C3 => "C3",
            BufId::Lat1 => "Lat1",
            BufId::Lat2 => "Lat2",
            BufId::Lat3 => "Lat3",
            BufId::G => "G",
            BufId::E1 => "E1",
            BufId::D1 => "D1",
            BufId::E2 => "E2",
            BufId::D2 => "D2",
            BufId::E3 => "E3",
            BufId::U3 => "U3",
            BufId::W2 => "W2",
            BufId::U2 => "U2",
            BufId::W1 => "W1",
            BufId::Hd => "Hd",
        }
    }

    /// True for the buffers that live across frames.
    pub const fn is_persistent(self) -> bool {
        (self as usize) < BufId::Img as usize
    }

    /// Lifetime `(first, last)` in the schedule, inclusive (persistent: the whole frame).
    pub const fn lifetime(self) -> (Step, Step) {
        use Step as S;
        match self {
            BufId::H1a
            | BufId::H1b
            | BufId::H2a
            | BufId::H2b
            | BufId::VoxPix
            | BufId::VoxDepth
            | BufId::Labels
            | BufId::WScratch => (S::Prep, S::LAST),
            BufId::Img => (S::Prep, S::C0),
            BufId::Depth => (S::Depth, S::Gdp),
            BufId::DepthTmp => (S::Depth, S::Depth),
            BufId::C0 => (S::C0, S::C1),
            BufId::C1 => (S::C1, S::Lat1),
            BufId::C2 => (S::C2, S::Lat2),
            BufId::C3 => (S::C3, S::Lat3),
            BufId::Lat1 => (S::Lat1, S::Gdp),
            BufId::Lat2 => (S::Lat2, S::Gdp),
            BufId::Lat3 => (S::Lat3, S::Gdp),
            BufId::G => (S::Gdp, S::E1),
            BufId::E1 => (S::E1, S::F1),
            BufId::D1 => (S::D1, S::E2),
            BufId::E2 => (S::E2, S::F2),
            BufId::D2 => (S::D2, S::E3),
            BufId::E3 => (S::E3, S::U3),
            BufId::U3 => (S::U3, S::Add2),
            BufId::W2 => (S::Warp2, S::F2),
            BufId::U2 => (S::U2, S::Add1),
            BufId::W1 => (S::Warp1, S::F1),
            BufId::Hd => (S::Hd, S::Cls),
        }
    }

    /// Size in bytes under `cfg` (the formulas of `docs/contracts.md`, with
    /// `E = elem_size(cfg.precision)`), saturating at `usize::MAX`. Requires a configuration
    /// with a valid grid scale and image divisor (see [`shape_ok`]); 0 otherwise.
    pub const fn size(self, cfg: &Config) -> usize {
        if !shape_ok(cfg) {
            return 0;
        }
        let e = elem_size(cfg.precision);
        let img = cfg.image().len();
        let l1 = cfg.grid(0).len();
        let l2 = cfg.grid(1).len();
        let l3 = cfg.grid(2).len();
        let ch0 = cfg.ch[0] as usize;
        let ch1 = cfg.ch[1] as usize;
        let ch2 = cfg.ch[2] as usize;
        let lat = cfg.lat as usize;
        match self {
            BufId::H1a | BufId::H1b | BufId::G | BufId::E1 | BufId::Hd => mul3(ch0, l1, e),
            BufId::H2a | BufId::H2b | BufId::D1 | BufId::E2 => mul3(ch1, l2, e),
            BufId::VoxPix | BufId::W1 => mul3(4, l1, 1),
            BufId::VoxDepth => mul3(2, l1, 1),
            BufId::Labels => l1,
            BufId::WScratch => match cfg.precision {
                Precision::F16 => mul3(4, max_weight_len(cfg), 1),
                Precision::F32 | Precision::Int8 => 0,
            },
            BufId::Img => mul3(3, img, e),
            BufId::Depth | BufId::DepthTmp => mul3(2, img, 1),
            BufId::C0 => mul3(cfg.enc[0] as usize, cfg.enc_dims(0).len(), e),
            BufId::C1 => mul3(cfg.enc[1] as usize, cfg.enc_dims(1).len(), e),
            BufId::C2 => mul3(cfg.enc[2] as usize, cfg.enc_dims(2).len(), e),
            BufId::C3 => mul3(cfg.enc[3] as usize, cfg.enc_dims(3).len(), e),
            BufId::Lat1 => mul3(lat, cfg.lateral_dims(0).len(), e),
            BufId::Lat2 => mul3(lat, cfg.lateral_dims(1).len(), e),
            BufId::Lat3 => mul3(lat, cfg.lateral_dims(2).len(), e),
            BufId::D2 | BufId::E3 => mul3(ch2, l3, e),
            BufId::U3 => mul3(ch1, l3, e),
            BufId::W2 => mul3(4, l2, 1),
            BufId::U2 => mul3(ch0, l2, e),
        }
    }
}

/// Largest `weight_len()` over the layers of `cfg` (elements).
pub const fn max_weight_len(cfg: &Config) -> usize {
    let mut m = 0;
    let mut i = 0;
    while i < LAYERS.len() {
        let n = cfg.conv(LAYERS[i]).weight_len();
        if n > m {
            m = n;
        }
        i += 1;
    }
    m
}

const fn mul3(a: usize, b: usize, c: usize) -> usize {
    a.saturating_mul(b).saturating_mul(c)
}

/// True when the grid scale and image divisor are ones the shape functions of [`Config`] accept
/// (the rest of [`Config::validate`] cannot make a size computation fail).
pub const fn shape_ok(cfg: &Config) -> bool {
    matches!(cfg.l1_scale, 1 | 2 | 4 | 8) && matches!(cfg.img_div, 1 | 2 | 4)
}

/// Why a plan cannot be made (the engine checks the caller's arena length itself:
/// `EngineError::ArenaTooSmall`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlanError {
    /// The configuration's grid scale or image divisor is invalid.
    BadConfig,
    /// The arena would not fit in `usize` on this target.
    TooLarge,
}

impl core::fmt::Display for PlanError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            PlanError::BadConfig => {
                f.write_str("configuration has an invalid grid scale or image divisor")
            }
            PlanError::TooLarge => f.write_str("arena does not fit in the address space"),
        }
    }
}

/// Placement of one buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BufPlan {
    /// Which buffer.
    pub id: BufId,
    /// Byte offset from the 64-aligned arena start (a multiple of [`ARENA_ALIGN`]).
    pub offset: usize,
    /// Size in bytes.
    pub size: usize,
    /// First step at which it is live.
    pub first: Step,
    /// Last step at which it is live (inclusive).
    pub last: Step,
}

impl BufPlan {
    /// Byte range in the aligned arena.
    pub const fn range(&self) -> Range<usize> {
        self.offset..self.offset.saturating_add(self.size)
    }

    /// True when the lifetimes of `self` and `o` share a step.
    pub const fn lifetime_overlaps(&self, o: &BufPlan) -> bool {
        (self.first as u8) <= (o.last as u8) && (o.first as u8) <= (self.last as u8)
    }

    /// True when the byte ranges of `self` and `o` share a byte.
    pub const fn memory_overlaps(&self, o: &BufPlan) -> bool {
        self.size > 0
            && o.size > 0
            && self.offset < o.offset.saturating_add(o.size)
            && o.offset < self.offset.saturating_add(self.size)
    }
}

/// The memory plan of a configuration: every buffer's offset, size and lifetime.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Plan {
    bufs: [BufPlan; NUM_BUFS],
    used: usize,
    error: Option<PlanError>,
}

const fn round_up(n: usize, a: usize) -> usize {
    match n.checked_add(a - 1) {
        Some(v) => v / a * a,
        None => usize::MAX,
    }
}

impl Plan {
    /// Computes the plan (greedy by size; see the module documentation). Never panics; an
    /// unusable configuration gives a plan with [`Plan::error`] set.
    pub const fn new(cfg: &Config) -> Plan {
        let mut bufs = [BufPlan {
            id: BufId::H1a,
            offset: 0,
            size: 0,
            first: Step::Prep,
            last: Step::Prep,
        }; NUM_BUFS];
        let mut i = 0;
        while i < NUM_BUFS {
            let id = BUFS[i];
            let (first, last) = id.lifetime();
            bufs[i] = BufPlan {
                id,
                offset: 0,
                size: id.size(cfg),
                first,
                last,
            };
            i += 1;
        }
        if !shape_ok(cfg) {
            return Plan {
                bufs,
                used: 0,
                error: Some(PlanError::BadConfig),
            };
        }
        // Placement order: size descending, ties by id (insertion sort, const-friendly).
        let mut order = [0usize; NUM_BUFS];
        let mut i = 0;
        while i < NUM_BUFS {
            order[i] = i;
            i += 1;
        }
        let mut i = 1;
        while i < NUM_BUFS {
            let mut j = i;
            while j > 0 && bufs[order[j - 1]].size < bufs[order[j]].size {
                let t = order[j - 1];
                order[j - 1] = order[j];
                order[j] = t;
                j -= 1;
            }
            i += 1;
        }
        let mut placed = [false; NUM_BUFS];
        let mut used = 0usize;
        let mut overflow = false;
        let mut k = 0;
        while k < NUM_BUFS {
            let b = order[k];
            let size = bufs[b].size;
            // Candidates: 0 and the aligned end of every conflicting placed buffer; take the
            // lowest candidate that conflicts with none.
            let mut best = usize::MAX;
            let mut c = 0;
            while c <= NUM_BUFS {
                let cand = if c == NUM_BUFS {
                    0
                } else if placed[c] && bufs[c].lifetime_overlaps(&bufs[b]) {
                    round_up(bufs[c].offset.saturating_add(bufs[c].size), ARENA_ALIGN)
                } else {
                    usize::MAX
                };
                if cand < best {
                    let end = cand.saturating_add(size);
                    let mut ok = end != usize::MAX;
                    let mut o = 0;
                    while ok && o < NUM_BUFS {
                        if placed[o]
                            && bufs[o].lifetime_overlaps(&bufs[b])
                            && bufs[o].size > 0
                            && size > 0
                            && cand < bufs[o].offset.saturating_add(bufs[o].size)
                            && bufs[o].offset < end
                        {
                            ok = false;
                        }
                        o += 1;
                    }
                    if ok {
                        best = cand;
                    }
                }
                c += 1;
            }
            if best == usize::MAX {
                overflow = true;
                best = 0;
            }
            bufs[b].offset = best;
            placed[b] = true;
            let end = best.saturating_add(size);
            if end == usize::MAX {
                overflow = true;
            }
            if end > used {
                used = end;
            }
            k += 1;
        }
        let used = round_up(used, ARENA_ALIGN);
        if overflow || used.checked_add(ARENA_ALIGN).is_none() {
            return Plan {
                bufs,
                used,
                error: Some(PlanError::TooLarge),
            };
        }
        Plan {
            bufs,
            used,
            error: None,
        }
    }

    /// The plan, or why it cannot be used.
    pub const fn try_new(cfg: &Config) -> Result<Plan, PlanError> {
        let p = Plan::new(cfg);
        match p.error {
            Some(e) => Err(e),
            None => Ok(p),
        }
    }

    /// Why this plan cannot be used, if it cannot.
    pub const fn error(&self) -> Option<PlanError> {
        self.error
    }

    /// Bytes the caller's arena must have: the buffers' extent plus [`ARENA_ALIGN`] of slack
    /// for aligning the start; `usize::MAX` for an unusable plan.
    pub const fn arena_len(&self) -> usize {
        match self.error {
            Some(_) => usize::MAX,
            None => self.used + ARENA_ALIGN,
        }
    }

    /// Extent of the buffers from the aligned arena start (without the slack).
    pub const fn used_len(&self) -> usize {
        self.used
    }

    /// Every buffer, in [`BufId`] order.
    pub const fn buffers(&self) -> &[BufPlan; NUM_BUFS] {
        &self.bufs
    }

    /// Placement of one buffer.
    pub const fn get(&self, id: BufId) -> BufPlan {
        self.bufs[id.index()]
    }

    /// Byte range of a buffer in the aligned arena.
    pub const fn range(&self, id: BufId) -> Range<usize> {
        self.bufs[id.index()].range()
    }

    /// Largest sum of the sizes of the buffers live at one step: the lower bound of any
    /// placement (64-byte rounding aside).
    pub const fn peak_live(&self) -> usize {
        let mut peak = 0;
        let mut s = 0;
        while s < NUM_STEPS {
            let mut sum = 0usize;
            let mut i = 0;
            while i < NUM_BUFS {
                let b = &self.bufs[i];
                if (b.first as usize) <= s && s <= (b.last as usize) {
                    sum = sum.saturating_add(b.size);
                }
                i += 1;
            }
            if sum > peak {
                peak = sum;
            }
            s += 1;
        }
        peak
    }
}

/// Arena bytes the engine needs for `cfg` (see [`Plan::arena_len`]); usable in `const` context.
pub const fn arena_len(cfg: &Config) -> usize {
    Plan::new(cfg).arena_len()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{SLCF_S, SLCF_T};

    /// The const-context use the firmware relies on.
    const S_ARENA: usize = arena_len(&SLCF_S);
    const T_ARENA: usize = arena_len(&SLCF_T);
    const T_PLAN: Plan = Plan::new(&SLCF_T);

    fn cfg(base: Config, p: Precision) -> Config {
        Config {
            precision: p,
            ..base
        }
    }

    fn check_no_conflicts(p: &Plan) {
        for (i, a) in p.buffers().iter().enumerate() {
            assert_eq!(a.offset % ARENA_ALIGN, 0, "{:?}", a.id);
            assert!(a.offset + a.size <= p.used_len());
            for b in p.buffers().iter().skip(i + 1) {
                if a.lifetime_overlaps(b) {
                    assert!(!a.memory_overlaps(b), "{:?} {:?}", a.id, b.id);
                }
            }
        }
    }

    // The budgets, checked at compile time.
    const _: () = assert!(S_ARENA <= 12 << 20, "SLCF-S int8 arena above 12 MiB");
    const _: () = assert!(T_ARENA <= 3 << 19, "SLCF-T int8 arena above 1.5 MiB");

    #[test]
    fn const_context_and_bounds() {
        let (s, t) = (
            Plan::new(&SLCF_S).arena_len(),
            Plan::new(&SLCF_T).arena_len(),
        );
        assert_eq!(S_ARENA, s);
        assert_eq!(T_PLAN.arena_len(), t);
        assert_eq!(T_ARENA, t);
        assert!(s <= 12 << 20, "{s}");
        assert!(t <= 3 << 19, "{t}");
    }

    #[test]
    fn no_live_overlap_in_any_precision() {
        for base in [SLCF_S, SLCF_T] {
            for p in [Precision::Int8, Precision::F32, Precision::F16] {
                let plan = Plan::new(&cfg(base, p));
                assert_eq!(plan.error(), None);
                check_no_conflicts(&plan);
                assert!(plan.used_len() >= plan.peak_live());
            }
        }
    }

    #[test]
    fn sizes_follow_the_contract() {
        let c = SLCF_S;
        let p = Plan::new(&c);
        let l1 = 128 * 128 * 16;
        assert_eq!(p.get(BufId::H1a).size, 8 * l1);
        assert_eq!(p.get(BufId::VoxPix).size, 4 * l1);
        assert_eq!(p.get(BufId::Img).size, 3 * 370 * 1220);
        assert_eq!(p.get(BufId::C3).size, 32 * 24 * 77);
        let f = Plan::new(&cfg(c, Precision::F32));
        assert_eq!(f.get(BufId::H1a).size, 4 * 8 * l1);
        assert_eq!(f.get(BufId::Depth).size, 2 * 370 * 1220);
        assert_eq!(f.get(BufId::W2).size, 4 * 64 * 64 * 8);
        assert_eq!(f.get(BufId::WScratch).size, 0);
        assert_eq!(p.get(BufId::WScratch).size, 0);
        let h = Plan::new(&cfg(c, Precision::F16));
        // Largest layer of SLCF-S: e3 or u3-sized 32x32x27 = 27648 weights.
        assert_eq!(h.get(BufId::WScratch).size, 4 * 32 * 32 * 27);
    }

    #[test]
    fn bad_configs_never_panic_and_cannot_be_satisfied() {
        let mut c = SLCF_S;
        c.l1_scale = 0;
        assert_eq!(Plan::try_new(&c), Err(PlanError::BadConfig));
        assert_eq!(arena_len(&c), usize::MAX);
        let mut c = SLCF_S;
        c.img_div = 3;
        assert_eq!(arena_len(&c), usize::MAX);
        assert_eq!(Plan::new(&c).error(), Some(PlanError::BadConfig));
    }
}
