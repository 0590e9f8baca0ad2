//! The engine inside a firmware: `no_std`, no heap, every buffer a `static` sized at compile time
//! by the `const fn`s of the configuration.
//!
//! ```text
//! cargo build --release -p slcf-core --example embed --target thumbv7em-none-eabihf  # Cortex-M7, SLCF-T
//! cargo run --release -p slcf-core --example embed [MODEL.slcf]                       # host, SLCF-S
//! ```
//!
//! The same code builds both ways. On a bare-metal target (`target_os = "none"`) it is a
//! `no_std`, `no_main` program for SLCF-T int8 (the Cortex-M7 configuration): the arena is a
//! 1,348,352-byte static, and the model file is expected in a static region that the boot loader
//! or the debugger fills before reset (as QEMU's loader does for `firmware-sim`'s `fw-m7`, which
//! is the complete firmware with a serial link, a vector table and a linker script). On the host
//! it is an ordinary program for SLCF-S int8 that reads the model file and runs two synthetic
//! frames, to show the loop working.
//!
//! What a firmware must provide is the [`Sensors`] trait: the calibration, one frame at a time
//! (image, LiDAR points, pose) and somewhere to put the labels.
#![cfg_attr(target_os = "none", no_std, no_main)]

use core::cell::UnsafeCell;
use core::sync::atomic::{AtomicBool, Ordering};

use slcf_core::camera::{Camera, CameraError, KITTI_P2, KITTI_TR};
use slcf_core::config::Config;
#[cfg(not(target_os = "none"))]
use slcf_core::config::SLCF_S;
#[cfg(target_os = "none")]
use slcf_core::config::SLCF_T;
use slcf_core::graph::{Engine, EngineError, FrameInputs};
use slcf_core::model::{ModelError, ModelFile};
use slcf_core::plan::arena_len;
use slcf_core::pose::Rigid;
use slcf_core::sparse_depth::{project_scan, SparseDepthError};

/// The configuration this firmware is built for: SLCF-T on the MCU, SLCF-S on the host.
#[cfg(target_os = "none")]
pub const CONFIG: Config = SLCF_T;
/// The configuration this firmware is built for: SLCF-T on the MCU, SLCF-S on the host.
#[cfg(not(target_os = "none"))]
pub const CONFIG: Config = SLCF_S;

/// Arena bytes, computed at compile time from the configuration (SLCF-T int8: 1,348,352).
pub const ARENA_LEN: usize = arena_len(&CONFIG);
/// Image bytes: RGB u8, interleaved, at the network's image size (SLCF-T: 610 x 185 x 3).
pub const IMAGE_LEN: usize = 3 * CONFIG.image().h * CONFIG.image().w;
/// Sparse-depth pixels (u16 each, 1/256 m, 0 = no point).
pub const DEPTH_LEN: usize = CONFIG.image().h * CONFIG.image().w;
/// Largest LiDAR scan accepted, in points (x, y z, remission: 16 bytes each).
pub const MAX_POINTS: usize = 130_000;
/// Largest model file accepted, in bytes.
pub const MODEL_MAX: usize = 512 << 10;

/// `N` bytes of static memory, 64-byte aligned, handed out once as `&'static mut [u8]`.
#[repr(C, align(64))]
struct Region<const N: usize> {
    bytes: UnsafeCell<[u8; N]>,
    taken: AtomicBool,
}

// SAFETY: the bytes are reachable only through the one `&mut` that `take` hands out (guarded by
// the atomic flag), so no two threads or interrupts can alias them.
unsafe impl<const N: usize> Sync for Region<N> {}

impl<const N: usize> Region<N> {
    /// A zeroed region (in `.bss`).
    const fn new() -> Self {
        Region {
            bytes: UnsafeCell::new([0; N]),
            taken: AtomicBool::new(false),
        }
    }

    /// The bytes, the first time; `None` after that.
    // Interior mutability through the UnsafeCell; the atomic flag makes the borrow unique.
    #[allow(clippy::mut_from_ref)]
    fn take(&'static self) -> Option<&'static mut [u8]> {
        if self.taken.swap(true, Ordering::AcqRel) {
            return None;
        }
        // SAFETY: the flag makes this the only reference ever created to the bytes, which live
        // for the whole program.
        Some(unsafe { &mut *self.bytes.get() })
    }
}

/// The engine's arena: `arena_len(&CONFIG)` bytes.
static ARENA: Region<ARENA_LEN> = Region::new();
/// The frame buffers the firmware fills (image, sparse depth, LiDAR scan).
static IMAGE: Region<IMAGE_LEN> = Region::new();
static DEPTH: Region<{ DEPTH_LEN * 2 }> = Region::new();
static POINTS: Region<{ MAX_POINTS * 16 }> = Region::new();

/// One frame's metadata from the sensors (the image and the points are written in place).
pub struct Frame {
    /// Points written into the scan buffer.
    pub points: usize,
    /// LiDAR pose in the world: `Tr^-1 * Pose * Tr` of KITTI's camera-0 pose.
    pub pose: Rigid,
    /// First frame of a drive: start from the learned initial state.
    pub seq_start: bool,
}

/// What the firmware's board support gives the engine.
pub trait Sensors {
    /// `P2` (camera projection) and `Tr` (LiDAR to camera 0), 3x4 row-major each.
    fn calibration(&mut self) -> ([f64; 12], [f64; 12]);
    /// Fills `image` (RGB HWC, `IMAGE_LEN` bytes) and `points` (x y z remission, metres, LiDAR
    /// frame); `None` when there are no more frames.
    fn capture(&mut self, image: &mut [u8], points: &mut [f32]) -> Option<Frame>;
    /// Receives the labels of a frame: one class per L1 voxel, flat `(x * Y + y) * Z + z`.
    fn publish(&mut self, labels: &[u8]);
}

/// Why the firmware stopped.
#[derive(Debug)]
pub enum Fault {
    /// A static region was taken twice (`run` called twice).
    Busy,
    /// The model file is invalid.
    Model(ModelError),
    /// The model is not for [`CONFIG`] (its arena would not fit the static one).
    WrongModel,
    /// The calibration is invalid.
    Camera(CameraError),
    /// The LiDAR scan could not be projected.
    Scan(SparseDepthError),
    /// The engine rejected its setup or a frame.
    Engine(EngineError),
}

/// The firmware: validate the model once, build the engine over the static arena, then one
/// `step` per frame until the sensors stop.
pub fn run(model_bytes: &[u8], sensors: &mut impl Sensors) -> Result<u64, Fault> {
    let model = ModelFile::parse(model_bytes).map_err(Fault::Model)?;
    if arena_len(model.config()) > ARENA_LEN {
        return Err(Fault::WrongModel);
    }
    let (arena, image, depth, points) =
        match (ARENA.take(), IMAGE.take(), DEPTH.take(), POINTS.take()) {
            (Some(a), Some(i), Some(d), Some(p)) => (a, i, d, p),
            _ => return Err(Fault::Busy),
        };
    // The u16 / f32 views of the byte regions (64-byte aligned, so the casts cannot fail).
    let depth: &mut [u16] = bytemuck::try_cast_slice_mut(depth).map_err(|_| Fault::Busy)?;
    let points: &mut [f32] = bytemuck::try_cast_slice_mut(points).map_err(|_| Fault::Busy)?;
    let (p2, tr) = sensors.calibration();
    let camera = Camera::new(&p2, &tr).map_err(Fault::Camera)?;
    let mut engine = Engine::new(&model, arena, &camera).map_err(Fault::Engine)?;
    let img_div = usize::from(model.config().img_div);
    let image_len = 3 * model.config().image().len();
    let depth_len = model.config().image().len();
    let image = image.get_mut(..image_len).ok_or(Fault::WrongModel)?;
    let depth = depth.get_mut(..depth_len).ok_or(Fault::WrongModel)?;
    while let Some(frame) = sensors.capture(image, points) {
        let scan = points
            .get(..frame.points.saturating_mul(4))
            .unwrap_or(&points[..]);
        project_scan(&camera, scan, img_div, depth).map_err(Fault::Scan)?;
        let inputs = FrameInputs {
            image,
            sparse_depth: depth,
            pose: frame.pose,
            seq_start: frame.seq_start,
        };
        let labels = engine.step(&inputs).map_err(Fault::Engine)?;
        sensors.publish(labels);
    }
    Ok(engine.frames())
}

#[cfg(target_os = "none")]
mod target {
    use super::*;

    /// The model file, written here by the boot loader or debugger before reset.
    #[no_mangle]
    static SLCF_MODEL: Region<MODEL_MAX> = Region::new();

    /// Board support of this sketch: KITTI's calibration, no frames (a real board reads its
    /// camera and LiDAR here).
    struct Board;

    impl Sensors for Board {
        fn calibration(&mut self) -> ([f64; 12], [f64; 12]) {
            (KITTI_P2, KITTI_TR)
        }
        fn capture(&mut self, _image: &mut [u8], _points: &mut [f32]) -> Option<Frame> {
            None
        }
        fn publish(&mut self, _labels: &[u8]) {}
    }

    /// Entry point (the reset handler of a real board's runtime).
    #[no_mangle]
    pub extern "C" fn _start() -> ! {
        if let Some(model) = SLCF_MODEL.take() {
            let _ = run(model, &mut Board);
        }
        loop {
            core::hint::spin_loop();
        }
    }

    #[panic_handler]
    fn panic(_: &core::panic::PanicInfo) -> ! {
        loop {
            core::hint::spin_loop();
        }
    }
}

#[cfg(not(target_os = "none"))]
fn main() -> std::process::ExitCode {
    /// Two synthetic frames: a grey image and a flat ground 1.73 m under the LiDAR, the car
    /// moving 0.5 m forward between them.
    struct Synthetic {
        frame: usize,
    }

    impl Sensors for Synthetic {
        fn calibration(&mut self) -> ([f64; 12], [f64; 12]) {
            (KITTI_P2, KITTI_TR)
        }

        fn capture(&mut self, image: &mut [u8], points: &mut [f32]) -> Option<Frame> {
            if self.frame == 2 {
                return None;
            }
            image.fill(128);
            let mut n = 0;
            for (i, p) in points.chunks_exact_mut(4).take(4000).enumerate() {
                let (x, y) = (5.0 + (i / 80) as f32 * 0.7, -12.0 + (i % 80) as f32 * 0.3);
                p.copy_from_slice(&[x, y, -1.73, 0.5]);
                n += 1;
            }
            let f = Frame {
                points: n,
                pose: Rigid::translation([0.5 * self.frame as f64, 0.0, 0.0]),
                seq_start: self.frame == 0,
            };
            self.frame += 1;
            Some(f)
        }

        fn publish(&mut self, labels: &[u8]) {
            let occupied = labels.iter().filter(|&&c| c != 0).count();
            println!(
                "embed: frame {}: {} labels, {occupied} occupied",
                self.frame - 1,
                labels.len()
            );
        }
    }

    let path = std::env::args().nth(1).unwrap_or_else(|| {
        concat!(env!("CARGO_MANIFEST_DIR"), "/../models/slcf-s.int8.slcf").into()
    });
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("embed: cannot read {path}: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    // The parser needs the file on a 16-byte boundary: copy it into a u128 buffer.
    let mut buf = vec![0u128; bytes.len().div_ceil(16)];
    let aligned = &mut bytemuck::cast_slice_mut::<u128, u8>(&mut buf)[..bytes.len()];
    aligned.copy_from_slice(&bytes);
    println!(
        "embed: static arena {ARENA_LEN} B (arena_len of SLCF-S int8), image {IMAGE_LEN} B, \
         sparse depth {} B, scan buffer {} B; model file {} B; on the stack: ModelFile {} B, \
         Engine {} B",
        DEPTH_LEN * 2,
        MAX_POINTS * 16,
        bytes.len(),
        core::mem::size_of::<ModelFile<'_>>(),
        core::mem::size_of::<Engine<'_, '_>>()
    );
    match run(aligned, &mut Synthetic { frame: 0 }) {
        Ok(frames) => {
            println!("embed: ok, {frames} frames");
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("embed: {e:?}");
            std::process::ExitCode::FAILURE
        }
    }
}
