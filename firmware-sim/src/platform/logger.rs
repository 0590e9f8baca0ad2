//! The defmt global logger: rzCOBS-encoded defmt frames appended to a semihosting file
//! (`defmt.bin`), decoded on the host by `defmt-print -e ELF < defmt.bin`.
//!
//! Single core, no interrupts: a flag guards against re-entrance (a log inside a log is
//! dropped); bytes are buffered and written on release.

use core::cell::UnsafeCell;
use core::sync::atomic::{AtomicBool, Ordering};

use super::semihosting;

struct State {
    encoder: defmt::Encoder,
    buf: [u8; 256],
    len: usize,
    handle: Option<usize>,
}

struct Shared(UnsafeCell<State>);

// SAFETY: the state is only touched between a successful `acquire` (TAKEN false -> true) and
// `release`, so at most one `&mut` exists at a time.
unsafe impl Sync for Shared {}

static TAKEN: AtomicBool = AtomicBool::new(false);
static STATE: Shared = Shared(UnsafeCell::new(State {
    encoder: defmt::Encoder::new(),
    buf: [0; 256],
    len: 0,
    handle: None,
}));

impl State {
    /// Runs `f` with the encoder and the buffer its bytes go to (borrowed apart).
    fn encode(&mut self, f: impl FnOnce(&mut defmt::Encoder, &mut Sink<'_>)) {
        let State {
            encoder,
            buf,
            len,
            handle,
        } = self;
        let mut st = Sink {
            buf,
            len,
            handle: *handle,
        };
        f(encoder, &mut st);
    }

    fn flush(&mut self) {
        if let (Some(h), Some(b)) = (self.handle, self.buf.get(..self.len)) {
            let _ = semihosting::write_handle(h, b);
        }
        self.len = 0;
    }
}

fn with_state(f: impl FnOnce(&mut State)) {
    if TAKEN.swap(true, Ordering::Acquire) {
        return;
    }
    // SAFETY: TAKEN was false and is now true: this is the only live reference.
    f(unsafe { &mut *STATE.0.get() });
    TAKEN.store(false, Ordering::Release);
}

/// Sends the log to the semihosting file `handle` from now on (before: dropped).
pub fn init(handle: usize) {
    with_state(|s| s.handle = Some(handle));
}

/// Writes out buffered bytes (also done at the end of every log frame).
pub fn flush() {
    with_state(|s| s.flush());
}

#[defmt::global_logger]
struct Logger;

/// Set while a defmt frame is open (between `acquire` and `release`).
static IN_FRAME: AtomicBool = AtomicBool::new(false);

// SAFETY: (the trait contract) acquire/release bracket every write; we take the TAKEN flag for
// the whole frame, so writes never run concurrently or re-entrantly.
unsafe impl defmt::Logger for Logger {
    fn acquire() {
        if TAKEN.swap(true, Ordering::Acquire) {
            return; // re-entrant log (e.g. a panic inside a log): dropped
        }
        IN_FRAME.store(true, Ordering::Relaxed);
        // SAFETY: TAKEN is held.
        let s = unsafe { &mut *STATE.0.get() };
        s.encode(|e, st| e.start_frame(|b| st.push(b)));
    }

    unsafe fn flush() {}

    unsafe fn release() {
        if !IN_FRAME.swap(false, Ordering::Relaxed) {
            return;
        }
        // SAFETY: TAKEN is held since `acquire`.
        let s = unsafe { &mut *STATE.0.get() };
        s.encode(|e, st| e.end_frame(|b| st.push(b)));
        s.flush();
        TAKEN.store(false, Ordering::Release);
    }

    unsafe fn write(bytes: &[u8]) {
        if !IN_FRAME.load(Ordering::Relaxed) {
            return;
        }
        // SAFETY: TAKEN is held since `acquire`.
        let s = unsafe { &mut *STATE.0.get() };
        s.encode(|e, st| e.write(bytes, |b| st.push(b)));
    }
}

/// Borrowed view of the buffer while the encoder is borrowed too.
struct Sink<'a> {
    buf: &'a mut [u8; 256],
    len: &'a mut usize,
    handle: Option<usize>,
}

impl Sink<'_> {
    fn push(&mut self, bytes: &[u8]) {
        for &b in bytes {
            if *self.len == self.buf.len() {
                if let (Some(h), Some(out)) = (self.handle, self.buf.get(..*self.len)) {
                    let _ = semihosting::write_handle(h, out);
                }
                *self.len = 0;
            }
            if let Some(slot) = self.buf.get_mut(*self.len) {
                *slot = b;
                *self.len += 1;
            }
        }
    }
}
