//! The engine allocates nothing: a counting global allocator sees zero allocations on this
//! thread across construction and 5 real frames (f32 and int8), with the hidden state carried.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use slcf_core::config::SLCF_T;
use slcf_core::graph::Engine;
use slcf_core::model::ModelFile;
use slcf_core::plan::arena_len;
use slcf_host::frames::SequenceInputs;
use slcf_host::kitti::Dataset;
use slcf_host::model_io::AlignedModelBytes;
use slcf_host::quantize::{calibrate, quantize_model, Estimator};
use slcf_host::synth::random_f32_model;

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static WATCH: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if WATCH.try_with(|w| w.get()).unwrap_or(false) {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
        System.alloc(l)
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        System.dealloc(p, l)
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if WATCH.try_with(|w| w.get()).unwrap_or(false) {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
        System.realloc(p, l, n)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn watched<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let before = ALLOCS.load(Ordering::SeqCst);
    WATCH.with(|w| w.set(true));
    let r = f();
    WATCH.with(|w| w.set(false));
    (r, ALLOCS.load(Ordering::SeqCst) - before)
}

#[test]
fn five_frames_allocate_nothing() {
    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let data = Dataset::open(&root).unwrap();
    let seq = SequenceInputs::open(&data, "09").unwrap();
    let f32b = AlignedModelBytes::from_slice(&random_f32_model(&SLCF_T, 11).unwrap());
    let fm = ModelFile::parse(f32b.as_bytes()).unwrap();
    let col = calibrate(&fm, &data, &["09".to_string()], Some(2), |_, _| {}).unwrap();
    let q8 = AlignedModelBytes::from_slice(&quantize_model(&fm, &col, Estimator::MinMax).unwrap());
    let frames: Vec<_> = (0..5).map(|f| seq.load(fm.config(), f).unwrap()).collect();
    // The counter itself must work (a test that cannot fail proves nothing).
    let (_, n) = watched(|| vec![1u8; 16]);
    assert_eq!(n, 1);
    for bytes in [&f32b, &q8] {
        let mut arena = vec![0u8; arena_len(ModelFile::parse(bytes.as_bytes()).unwrap().config())];
        let (labels_sum, n) = watched(|| {
            let model = ModelFile::parse(bytes.as_bytes()).unwrap();
            let mut eng = Engine::new(&model, &mut arena, &seq.camera).unwrap();
            let mut s = 0u64;
            for (i, f) in frames.iter().enumerate() {
                let l = eng.step(&f.inputs(i == 0)).unwrap();
                s += l.iter().map(|&x| u64::from(x)).sum::<u64>();
            }
            s
        });
        println!("5 frames ran, label sum {labels_sum}, allocations {n}");
        assert_eq!(n, 0, "the engine allocated {n} times");
    }
}
