//! Fault soak of the firmware frame loop on the host simulator, with the shipped int8 SLCF-S
//! model and the real kitti-mini frames (raw LiDAR points, projected by the firmware).
//!
//! A deterministic "host" cycles the six sequences frame by frame and corrupts about one message
//! in ten, in every class of the README's fault policy: transport (truncation, bit flips,
//! garbage), wrong sizes (image, point count), non-finite points and poses, pose jumps, repeated
//! and out-of-order frames, a changed calibration and a sequence start in the middle. After each
//! message it checks the answers against the policy; after every good frame the labels must
//! equal a clean run's (the same good frames run directly through `slcf-core`, starting where
//! the policy says the state starts), and the painted-arena high-water must not grow.
//!
//! Two runs of the same soak: 300 messages in the test command (CI), and the full soak of the
//! issue, 2,000 messages (`cargo test --release -p slcf-tests --test fault_soak -- --ignored
//! --nocapture`, a few minutes); `SLCF_SOAK_MESSAGES` overrides the count of either.

use std::cell::RefCell;
use std::collections::{BTreeMap, HashMap};
use std::convert::Infallible;
use std::rc::Rc;
use std::time::Instant;

use slcf_core::camera::Camera;
use slcf_core::graph::{Engine, FrameInputs};
use slcf_core::model::ModelFile;
use slcf_core::plan::arena_len;
use slcf_core::pose::{velo_pose, Rigid};
use slcf_core::sparse_depth::project_scan;
use slcf_firmware::app::{App, Board, LoopConfig};
use slcf_firmware::clock::NoStackProbe;
use slcf_firmware::codec::{
    cobs_frame, decode_answers, encode_stop, request_bytes, Decoded, DepthData,
};
use slcf_firmware::infer::EngineInference;
use slcf_firmware::sim::{SimBuffers, SimClock, SimDelay, SimPin};
use slcf_firmware::wire::{Calib, DepthKind, ErrorKind, FrameHeader, Request, StateStart, VERSION};
use slcf_host::kitti::Dataset;
use slcf_host::model_io::load_aligned;

const SEQS: [&str; 6] = ["00", "02", "03", "05", "07", "09"];
/// Extra point capacity of the firmware buffer beyond the largest real scan (room for the
/// injected NaN/inf points).
const SPARE_POINTS: usize = 4096;

// The schedule's generator.
use slcf_tests::SplitMix64 as Rng;

/// One real frame as the host sends it.
struct Clip {
    frame: u32,
    image: Vec<u8>,
    points: Vec<f32>,
    pose: [f64; 12],
}

struct Seq {
    calib: Calib,
    clips: Vec<Clip>,
}

/// The fault classes of the README's policy (plus `Good`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
enum Kind {
    Good,
    Truncated,
    BitFlips,
    Garbage,
    WrongImageSize,
    TooManyPoints,
    NonFinitePoints,
    NonFinitePose,
    PoseJump,
    Repeated,
    OutOfOrder,
    CalibChanged,
    SeqStartMidway,
}

const FAULTS: [Kind; 12] = [
    Kind::Truncated,
    Kind::BitFlips,
    Kind::Garbage,
    Kind::WrongImageSize,
    Kind::TooManyPoints,
    Kind::NonFinitePoints,
    Kind::NonFinitePose,
    Kind::PoseJump,
    Kind::Repeated,
    Kind::OutOfOrder,
    Kind::CalibChanged,
    Kind::SeqStartMidway,
];

/// What the policy says the answers to one message must be.
#[derive(Clone, Debug)]
enum Expect {
    /// One result for `(seq, frame)` whose state started at `start` (a clean run from there)
    /// with this [`StateStart`].
    Result {
        seq: usize,
        start: u32,
        frame: u32,
        state: StateStart,
    },
    /// One or more error answers (transport damage: which one depends on where it hit).
    Errors,
    /// Exactly one error of this kind.
    Error(ErrorKind),
}

/// The clean run: the same frames through `slcf-core` directly. Every `(seq, start, frame)`
/// is computed once (the engine goes on from the last one when asked for the next frame of
/// the same segment) and cached.
struct Reference<'m, 'a> {
    engine: Engine<'m, 'a>,
    img_div: usize,
    cache: HashMap<(usize, u32, u32), Vec<u8>>,
    /// The segment the engine's state belongs to: `(seq, start, last frame run)`.
    at: Option<(usize, u32, u32)>,
    steps: usize,
}

impl Reference<'_, '_> {
    fn labels(&mut self, seqs: &[Seq], seq: usize, start: u32, frame: u32) -> &[u8] {
        if !self.cache.contains_key(&(seq, start, frame)) {
            let s = &seqs[seq];
            let cam = Camera::new(&s.calib.p2, &s.calib.tr).unwrap();
            let tr = Rigid::from_3x4(&s.calib.tr).unwrap();
            let from = match self.at {
                Some((q, st, last)) if q == seq && st == start && last < frame => last + 1,
                _ => {
                    self.engine.set_camera(&cam).unwrap();
                    start
                }
            };
            let mut depth = vec![0u16; self.engine.config().image().len()];
            for c in s
                .clips
                .iter()
                .filter(|c| c.frame >= from && c.frame <= frame)
            {
                project_scan(&cam, &c.points, self.img_div, &mut depth).unwrap();
                let pose = velo_pose(&Rigid::from_3x4(&c.pose).unwrap(), &tr);
                let l = self
                    .engine
                    .step(&FrameInputs {
                        image: &c.image,
                        sparse_depth: &depth,
                        pose,
                        seq_start: c.frame == start,
                    })
                    .unwrap();
                self.steps += 1;
                self.cache.insert((seq, start, c.frame), l.to_vec());
            }
            self.at = Some((seq, start, frame));
        }
        &self.cache[&(seq, start, frame)]
    }
}

/// The host: the schedule, the messages, the answer checks.
struct Host<'r, 'm, 'a> {
    seqs: Vec<Seq>,
    rng: Rng,
    budget: usize,
    sent: usize,
    /// The message being delivered, and how much of it is out.
    cur: Vec<u8>,
    pos: usize,
    cur_expect: Option<(Kind, Expect)>,
    stop_sent: bool,
    /// Answers written by the firmware since the last check.
    answers: Vec<u8>,
    /// Cursor: next (sequence, frame index) to deliver.
    seq: usize,
    idx: usize,
    /// The frame of the current sequence the policy expects next to be accepted, and where
    /// the state of the current segment started (`None`: no sequence running).
    segment: Option<u32>,
    /// The last accepted frame was a pose jump (the next one jumps back).
    jumped: bool,
    /// A frame that must be resent after a rejected copy.
    resend: bool,
    /// Faults chosen so far.
    faults_sent: usize,
    reference: &'r mut Reference<'m, 'a>,
    img_w: u16,
    img_h: u16,
    max_points: usize,
    plan_len: usize,
    // Counts.
    by_kind: BTreeMap<Kind, usize>,
    answers_by: BTreeMap<String, usize>,
    results_checked: usize,
    arena_hw: Vec<u32>,
    failures: Vec<String>,
    ready_seen: bool,
}

fn header(dims: (u16, u16), calib: Calib, c: &Clip, seq_start: bool) -> FrameHeader {
    FrameHeader {
        version: VERSION,
        frame: c.frame,
        seq_start,
        img_w: dims.0,
        img_h: dims.1,
        depth: DepthKind::Points {
            n: (c.points.len() / 4) as u32,
        },
        pose: c.pose,
        calib,
    }
}

fn encode(h: &FrameHeader, image: &[u8], points: &[f32]) -> Vec<u8> {
    request_bytes(&Request::Frame(*h), image, Some(DepthData::Points(points)))
}

impl Host<'_, '_, '_> {
    fn count_answer(&mut self, a: &Decoded) {
        let k = match a {
            Decoded::Ready(_) => "ready".to_string(),
            Decoded::Result { msg, .. } => format!("result/{:?}", msg.state),
            Decoded::Error(e) => format!("error/{:?}", e.kind),
            Decoded::Bye(_) => "bye".to_string(),
        };
        *self.answers_by.entry(k).or_default() += 1;
    }

    /// Checks the answers to the message just delivered.
    fn check(&mut self) {
        let raw = std::mem::take(&mut self.answers);
        let answers = match decode_answers(&raw) {
            Ok(a) => a,
            Err(e) => {
                self.failures
                    .push(format!("message {}: answers do not decode: {e}", self.sent));
                return;
            }
        };
        for a in &answers {
            self.count_answer(a);
        }
        let Some((kind, expect)) = self.cur_expect.take() else {
            // Before the first message: the boot message only.
            if !matches!(answers.as_slice(), [Decoded::Ready(_)]) {
                self.failures
                    .push(format!("boot: expected Ready, got {answers:?}"));
            }
            self.ready_seen = true;
            return;
        };
        let at = format!("message {} ({kind:?})", self.sent);
        match expect {
            Expect::Result {
                seq,
                start,
                frame,
                state,
            } => {
                let [Decoded::Result { msg, labels }] = answers.as_slice() else {
                    self.failures
                        .push(format!("{at}: expected one result, got {answers:?}"));
                    return;
                };
                if msg.frame != frame || msg.state != state {
                    self.failures.push(format!(
                        "{at}: result for frame {} state {:?}, expected frame {frame} state {state:?}",
                        msg.frame, msg.state
                    ));
                }
                let want = self.reference.labels(&self.seqs, seq, start, frame);
                if labels.as_slice() != want {
                    let differ = labels.iter().zip(want).filter(|(a, b)| a != b).count();
                    self.failures.push(format!(
                        "{at}: labels of seq {} frame {frame} (state from {start}) differ from the clean run in {differ} voxels",
                        SEQS[seq]
                    ));
                }
                if msg.arena_high_water as usize > self.plan_len {
                    self.failures.push(format!(
                        "{at}: arena high-water {} beyond the plan's {}",
                        msg.arena_high_water, self.plan_len
                    ));
                }
                self.arena_hw.push(msg.arena_high_water);
                self.results_checked += 1;
            }
            Expect::Errors => {
                if answers.is_empty() || !answers.iter().all(|a| matches!(a, Decoded::Error(_))) {
                    self.failures
                        .push(format!("{at}: expected only errors, got {answers:?}"));
                }
            }
            Expect::Error(k) => {
                let ok = matches!(answers.as_slice(), [Decoded::Error(e)] if e.kind == k);
                if !ok {
                    self.failures
                        .push(format!("{at}: expected error {k:?}, got {answers:?}"));
                }
            }
        }
    }

    /// The good frame the cursor points at (`frame`), accepted: its expectation, and the state
    /// update.
    fn accept(&mut self, frame: u32, seq_start: bool, jump: bool) -> Expect {
        let state = if seq_start {
            StateStart::Initial
        } else if jump || self.jumped {
            StateStart::PoseJump
        } else {
            StateStart::Carried
        };
        let start = match (state, self.segment) {
            (StateStart::Carried, Some(s)) => s,
            _ => frame,
        };
        self.segment = Some(start);
        self.jumped = jump;
        Expect::Result {
            seq: self.seq,
            start,
            frame,
            state,
        }
    }

    fn advance(&mut self, seqs: &[Seq]) {
        self.idx += 1;
        if self.idx == seqs[self.seq].clips.len() {
            self.idx = 0;
            self.seq = (self.seq + 1) % seqs.len();
            self.segment = None;
            self.jumped = false;
        }
    }

    /// Builds the next message (decoded bytes before COBS, or a raw COBS frame) and its
    /// expectation.
    fn next_message(&mut self) -> (Kind, Vec<u8>, Expect) {
        let seqs = std::mem::take(&mut self.seqs);
        let m = self.build_message(&seqs);
        self.seqs = seqs;
        m
    }

    fn build_message(&mut self, seqs: &[Seq]) -> (Kind, Vec<u8>, Expect) {
        let first = self.segment.is_none();
        let (si, idx) = (self.seq, self.idx);
        let clip = &seqs[si].clips[idx];
        let dims = (self.img_w, self.img_h);
        let calib = seqs[si].calib;
        let good_h = header(dims, calib, clip, first);
        let mid = !first && idx + 1 < seqs[si].clips.len();
        let fault = if self.resend || self.rng.below(10) != 0 {
            Kind::Good
        } else {
            // Round-robin over the classes, so that even a short soak sends every one.
            let k = FAULTS[self.faults_sent % FAULTS.len()];
            self.faults_sent += 1;
            match k {
                // These need a running sequence (and a next frame for out-of-order); a jump
                // right after a jump could land near the first one, so not twice in a row.
                Kind::Repeated | Kind::CalibChanged | Kind::SeqStartMidway | Kind::OutOfOrder
                    if !mid =>
                {
                    Kind::Truncated
                }
                Kind::PoseJump if !mid || self.jumped => Kind::Truncated,
                k => k,
            }
        };
        *self.by_kind.entry(fault).or_default() += 1;
        let good = || cobs_frame(&encode(&good_h, &clip.image, &clip.points));
        let transport = |s: &mut Self| {
            s.resend = true;
            Expect::Errors
        };
        match fault {
            Kind::Good => {
                self.resend = false;
                let bytes = good();
                let e = self.accept(clip.frame, first, false);
                self.advance(seqs);
                (fault, bytes, e)
            }
            Kind::Truncated => {
                let mut b = good();
                let cut = 1 + self.rng.below(b.len() as u64 - 2) as usize;
                b.truncate(cut);
                b.push(0);
                (fault, b, transport(self))
            }
            Kind::BitFlips => {
                // 1-8 distinct bits anywhere but the final delimiter (a flip may also make a
                // new delimiter: the message then arrives as two damaged frames).
                let mut b = good();
                let n = 1 + self.rng.below(8) as usize;
                let mut bits = std::collections::BTreeSet::new();
                while bits.len() < n {
                    bits.insert(self.rng.below(8 * (b.len() as u64 - 1)));
                }
                for bit in bits {
                    b[(bit / 8) as usize] ^= 1 << (bit % 8);
                }
                (fault, b, transport(self))
            }
            Kind::Garbage => {
                let n = 1 + self.rng.below(3000) as usize;
                let mut b: Vec<u8> = (0..n).map(|_| (self.rng.next_u64() | 1) as u8).collect();
                b.push(0);
                (fault, b, transport(self))
            }
            Kind::WrongImageSize => {
                let mut h = good_h;
                h.img_w -= 1 + self.rng.below(8) as u16;
                let px = usize::from(h.img_w) * usize::from(h.img_h) * 3;
                let b = cobs_frame(&encode(&h, &clip.image[..px], &clip.points));
                self.resend = true;
                (fault, b, Expect::Error(ErrorKind::ImageSize))
            }
            Kind::TooManyPoints => {
                let mut h = good_h;
                h.depth = DepthKind::Points {
                    n: (self.max_points + 1) as u32,
                };
                let b = cobs_frame(&encode(&h, &clip.image, &clip.points));
                self.resend = true;
                (fault, b, Expect::Error(ErrorKind::DepthSize))
            }
            Kind::NonFinitePoints => {
                // Real points plus up to SPARE_POINTS NaN/inf ones interleaved: the rasterizer
                // skips them, so the labels are the clean frame's.
                let extra = 1 + self.rng.below(SPARE_POINTS as u64) as usize;
                let real = clip.points.len() / 4;
                let mut at: Vec<usize> = (0..extra)
                    .map(|_| self.rng.below(real as u64 + 1) as usize)
                    .collect();
                at.sort_unstable();
                let mut pts = Vec::with_capacity(clip.points.len() + 4 * extra);
                let mut next = at.iter().peekable();
                for (i, p) in clip
                    .points
                    .chunks_exact(4)
                    .chain([[0.0f32; 4].as_slice()])
                    .enumerate()
                {
                    while next.next_if(|&&a| a == i).is_some() {
                        let k = pts.len();
                        let mut bad = [1.0f32, 2.0, 0.5, 0.1];
                        bad[k % 3] = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][(k / 3) % 3];
                        pts.extend_from_slice(&bad);
                    }
                    if i < real {
                        pts.extend_from_slice(p);
                    }
                }
                let mut h = good_h;
                h.depth = DepthKind::Points {
                    n: (pts.len() / 4) as u32,
                };
                let b = cobs_frame(&encode(&h, &clip.image, &pts));
                self.resend = false;
                let e = self.accept(clip.frame, first, false);
                self.advance(seqs);
                (fault, b, e)
            }
            Kind::NonFinitePose => {
                let mut h = good_h;
                h.pose[self.rng.below(12) as usize] = if self.rng.below(2) == 0 {
                    f64::NAN
                } else {
                    f64::INFINITY
                };
                let b = cobs_frame(&encode(&h, &clip.image, &clip.points));
                self.resend = true;
                (fault, b, Expect::Error(ErrorKind::NonFinite))
            }
            Kind::PoseJump => {
                // 30-80 m off (a relocalization): the frame starts from the initial state, and
                // the next good frame (back at the true pose) jumps again.
                let mut h = good_h;
                let d = 30.0 + self.rng.below(50) as f64;
                h.pose[3] += d;
                let b = cobs_frame(&encode(&h, &clip.image, &clip.points));
                self.resend = false;
                let e = self.accept(clip.frame, false, true);
                self.advance(seqs);
                (fault, b, e)
            }
            Kind::Repeated => {
                let prev = &seqs[si].clips[idx - 1];
                let h = header(dims, calib, prev, false);
                let b = cobs_frame(&encode(&h, &prev.image, &prev.points));
                (fault, b, Expect::Error(ErrorKind::OutOfOrder))
            }
            Kind::OutOfOrder => {
                let next = &seqs[si].clips[idx + 1];
                let h = header(dims, calib, next, false);
                let b = cobs_frame(&encode(&h, &next.image, &next.points));
                (fault, b, Expect::Error(ErrorKind::OutOfOrder))
            }
            Kind::CalibChanged => {
                let mut h = good_h;
                h.calib.p2[0] *= 1.01;
                let b = cobs_frame(&encode(&h, &clip.image, &clip.points));
                self.resend = true;
                (fault, b, Expect::Error(ErrorKind::CalibChanged))
            }
            Kind::SeqStartMidway => {
                let mut h = good_h;
                h.seq_start = true;
                let b = cobs_frame(&encode(&h, &clip.image, &clip.points));
                self.resend = false;
                let e = self.accept(clip.frame, true, false);
                self.advance(seqs);
                (fault, b, e)
            }
        }
    }

    /// Fills `buf` from the current message; at a message boundary, checks the answers to the
    /// previous one and builds the next.
    fn read(&mut self, buf: &mut [u8]) -> usize {
        if self.pos == self.cur.len() {
            self.check();
            if self.sent == self.budget {
                if self.stop_sent {
                    return 0;
                }
                self.stop_sent = true;
                self.cur = encode_stop();
            } else {
                let (kind, bytes, expect) = self.next_message();
                self.cur = bytes;
                self.cur_expect = Some((kind, expect));
                self.sent += 1;
            }
            self.pos = 0;
        }
        let n = buf.len().min(self.cur.len() - self.pos);
        buf[..n].copy_from_slice(&self.cur[self.pos..self.pos + n]);
        self.pos += n;
        n
    }
}

struct Rx<'r, 'm, 'a>(Rc<RefCell<Host<'r, 'm, 'a>>>);
impl embedded_io::ErrorType for Rx<'_, '_, '_> {
    type Error = Infallible;
}
impl embedded_io::Read for Rx<'_, '_, '_> {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Infallible> {
        Ok(self.0.borrow_mut().read(buf))
    }
}
struct Tx<'r, 'm, 'a>(Rc<RefCell<Host<'r, 'm, 'a>>>);
impl embedded_io::ErrorType for Tx<'_, '_, '_> {
    type Error = Infallible;
}
impl embedded_io::Write for Tx<'_, '_, '_> {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Infallible> {
        self.0.borrow_mut().answers.extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> Result<(), Infallible> {
        Ok(())
    }
}

#[test]
fn fault_soak_300_messages() {
    soak(300);
}

#[test]
#[ignore = "the full 2,000-message soak takes minutes: run with --ignored"]
fn fault_soak_2000_messages() {
    soak(2000);
}

fn soak(default_messages: usize) {
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let budget: usize = std::env::var("SLCF_SOAK_MESSAGES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default_messages);
    let model_path = slcf_tests::shipped_model("slcf-s.int8.slcf");
    let bytes = load_aligned(&model_path).unwrap();
    let model = ModelFile::parse(&bytes).unwrap();
    let cfg = *model.config();
    let img = cfg.image();
    let t0 = Instant::now();

    // The frames, as the host sends them.
    let data = Dataset::open(&root).unwrap();
    let mut seqs = Vec::new();
    let mut max_real = 0usize;
    for name in SEQS {
        let inputs = slcf_host::frames::SequenceInputs::open(&data, name).unwrap();
        let kc = inputs.sequence().calib().unwrap();
        let calib = Calib {
            p2: kc.p2(),
            tr: kc.tr,
        };
        let mut clips = Vec::new();
        for &frame in &inputs.frames {
            let fd = inputs.load(&cfg, frame).unwrap();
            let scan = inputs.sequence().scan(frame).unwrap();
            let points: Vec<f32> = scan.points.iter().flatten().copied().collect();
            max_real = max_real.max(points.len() / 4);
            let pose = inputs.sequence().pose_of(&inputs.poses, frame).unwrap();
            clips.push(Clip {
                frame,
                image: fd.image,
                points,
                pose,
            });
        }
        assert!(clips.len() >= 3, "sequence {name} needs 3 frames");
        seqs.push(Seq { calib, clips });
    }
    let max_points = max_real + SPARE_POINTS;
    let load_secs = t0.elapsed().as_secs_f64();

    // The clean run.
    let mut ref_arena = vec![0u8; arena_len(&cfg)];
    let cam0 = Camera::new(&seqs[0].calib.p2, &seqs[0].calib.tr).unwrap();
    let mut reference = Reference {
        engine: Engine::new(&model, &mut ref_arena, &cam0).unwrap(),
        img_div: cfg.img_div as usize,
        cache: HashMap::new(),
        at: None,
        steps: 0,
    };

    // The firmware under test, with a painted arena.
    let mut fw_arena = vec![0u8; arena_len(&cfg)];
    let plan_len = slcf_core::plan::Plan::new(&cfg).used_len();
    let inf = EngineInference::new_painted(&model, &mut fw_arena);
    let mut sim_bufs = SimBuffers::new(img.w as u16, img.h as u16, max_points);
    let mut app = App::new(inf, sim_bufs.as_frame_buffers(), LoopConfig::default());
    let host = Rc::new(RefCell::new(Host {
        seqs,
        rng: Rng(0x50AC_2026),
        budget,
        sent: 0,
        cur: Vec::new(),
        pos: 0,
        cur_expect: None,
        stop_sent: false,
        answers: Vec::new(),
        seq: 0,
        idx: 0,
        segment: None,
        jumped: false,
        resend: false,
        faults_sent: 0,
        reference: &mut reference,
        img_w: img.w as u16,
        img_h: img.h as u16,
        max_points,
        plan_len,
        by_kind: BTreeMap::new(),
        answers_by: BTreeMap::new(),
        results_checked: 0,
        arena_hw: Vec::new(),
        failures: Vec::new(),
        ready_seen: false,
    }));
    let mut board = Board {
        rx: Rx(host.clone()),
        tx: Tx(host.clone()),
        busy: SimPin::default(),
        delay: SimDelay::default(),
        clock: SimClock::default(),
        stack: NoStackProbe,
    };
    let t1 = Instant::now();
    let summary = app
        .run(&mut board)
        .expect("the loop never stops on bad input");
    let run_secs = t1.elapsed().as_secs_f64();
    drop(board);
    let mut h = Rc::try_unwrap(host).ok().expect("sole owner").into_inner();
    // The Bye after Stop.
    let bye = decode_answers(&std::mem::take(&mut h.answers)).unwrap();
    assert!(
        matches!(bye.as_slice(), [Decoded::Bye(b)] if b.frames_ok == summary.frames_ok),
        "{bye:?}"
    );
    assert!(summary.stopped);
    for a in &bye {
        h.count_answer(a);
    }

    let faults: usize = h
        .by_kind
        .iter()
        .filter(|(k, _)| **k != Kind::Good)
        .map(|(_, n)| n)
        .sum();
    println!(
        "fault soak: {} messages ({} good, {} faulty = {:.1} %), {} results checked against the clean run ({} reference steps), {:.1} s run + {:.1} s loading",
        h.sent,
        h.by_kind.get(&Kind::Good).copied().unwrap_or(0),
        faults,
        100.0 * faults as f64 / h.sent.max(1) as f64,
        h.results_checked,
        h.reference.steps,
        run_secs,
        load_secs
    );
    println!("messages by class:");
    for (k, n) in &h.by_kind {
        println!("  {k:?}: {n}");
    }
    println!("answers by kind:");
    for (k, n) in &h.answers_by {
        println!("  {k}: {n}");
    }
    let hw_min = h.arena_hw.iter().min().copied().unwrap_or(0);
    let hw_max = h.arena_hw.iter().max().copied().unwrap_or(0);
    println!(
        "arena high-water (painted): {hw_min}..{hw_max} B over {} results; plan {plan_len} B; loop summary {summary:?}",
        h.arena_hw.len()
    );

    assert!(h.ready_seen);
    assert_eq!(h.sent, budget);
    assert!(
        h.failures.is_empty(),
        "{} failures, first: {:#?}",
        h.failures.len(),
        &h.failures[..h.failures.len().min(10)]
    );
    assert_eq!(h.results_checked as u32, summary.frames_ok);
    // Once both hidden-state buffers are in use (after two frames), the high-water never grows.
    let settled = h.arena_hw.iter().take(2).max().copied().unwrap_or(0);
    assert!(
        h.arena_hw.iter().all(|&v| v <= settled),
        "arena high-water grew after the second frame: {settled} then up to {hw_max}"
    );
    if budget >= 300 {
        assert!(
            (0.07..0.13).contains(&(faults as f64 / budget as f64)),
            "fault rate"
        );
        for k in FAULTS {
            assert!(
                h.by_kind.get(&k).copied().unwrap_or(0) >= (budget / 400).max(1),
                "fault class {k:?} sent only {:?} times",
                h.by_kind.get(&k)
            );
        }
    }
}
