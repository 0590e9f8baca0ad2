//! ARM semihosting: the debugger/emulator call interface (`hlt #0xf000` on AArch64,
//! `bkpt 0xab` on Thumb), used for files, console and the exit status.
//!
//! Operation numbers and parameter blocks follow the Arm semihosting specification v3:
//! every call takes an operation in r0/x0 and a pointer to a block of native words in r1/x1.

use embedded_io::{ErrorKind, ErrorType};

const SYS_OPEN: usize = 0x01;
const SYS_CLOSE: usize = 0x02;
const SYS_WRITE0: usize = 0x04;
const SYS_WRITE: usize = 0x05;
const SYS_READ: usize = 0x06;
const SYS_FLEN: usize = 0x0C;
#[cfg(target_arch = "aarch64")]
const SYS_EXIT: usize = 0x18;
#[cfg(not(target_arch = "aarch64"))]
const SYS_EXIT_EXTENDED: usize = 0x20;
const ADP_STOPPED_APPLICATION_EXIT: usize = 0x20026;

/// File open modes (`fopen` equivalents).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// `"rb"`.
    ReadBinary = 1,
    /// `"wb"`: create or truncate.
    WriteBinary = 5,
}

/// # Safety
/// `arg` must point to the parameter block the operation expects (or be the value it
/// expects), valid for the duration of the call.
#[cfg(target_arch = "aarch64")]
unsafe fn call(op: usize, arg: usize) -> isize {
    let r: usize;
    // SAFETY: the semihosting trap reads/writes only the caller's parameter block and buffers.
    unsafe {
        core::arch::asm!("hlt #0xf000", inout("x0") op => r, in("x1") arg, options(nostack));
    }
    r as isize
}

/// # Safety
/// As the AArch64 variant.
#[cfg(target_arch = "arm")]
unsafe fn call(op: usize, arg: usize) -> isize {
    let r: usize;
    // SAFETY: the semihosting trap reads/writes only the caller's parameter block and buffers.
    unsafe {
        core::arch::asm!("bkpt #0xab", inout("r0") op => r, in("r1") arg, options(nostack));
    }
    r as isize
}

/// Ends the emulation with an exit status.
pub fn exit(code: u32) -> ! {
    let block = [ADP_STOPPED_APPLICATION_EXIT, code as usize];
    #[cfg(target_arch = "aarch64")]
    let op = SYS_EXIT;
    #[cfg(not(target_arch = "aarch64"))]
    let op = SYS_EXIT_EXTENDED;
    // SAFETY: the block is two native words, as SYS_EXIT (A64) / SYS_EXIT_EXTENDED expect.
    unsafe {
        call(op, block.as_ptr() as usize);
    }
    // Not reached under an emulator; on a board without a debugger, stop here.
    loop {
        core::hint::spin_loop();
    }
}

/// Writes a NUL-terminated message to the debug console (QEMU's stderr/stdout).
pub fn write0(msg: &core::ffi::CStr) {
    // SAFETY: SYS_WRITE0 takes a pointer to a NUL-terminated string, which `CStr` guarantees.
    unsafe {
        call(SYS_WRITE0, msg.as_ptr() as usize);
    }
}

/// A semihosting file error.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HostIoError;

impl core::fmt::Display for HostIoError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("semihosting I/O error")
    }
}

impl core::error::Error for HostIoError {}

impl embedded_io::Error for HostIoError {
    fn kind(&self) -> ErrorKind {
        ErrorKind::Other
    }
}

/// A file on the host, opened through semihosting.
pub struct File {
    handle: usize,
}

impl File {
    /// Opens `name` (relative to QEMU's working directory).
    pub fn open(name: &core::ffi::CStr, mode: Mode) -> Result<File, HostIoError> {
        let len = name.to_bytes().len();
        let block = [name.as_ptr() as usize, mode as usize, len];
        // SAFETY: SYS_OPEN takes {name pointer (NUL-terminated), mode, length}.
        let h = unsafe { call(SYS_OPEN, block.as_ptr() as usize) };
        if h < 0 {
            return Err(HostIoError);
        }
        Ok(File { handle: h as usize })
    }

    /// Length of the file in bytes.
    pub fn len(&self) -> Result<usize, HostIoError> {
        let block = [self.handle];
        // SAFETY: SYS_FLEN takes {handle}.
        let n = unsafe { call(SYS_FLEN, block.as_ptr() as usize) };
        usize::try_from(n).map_err(|_| HostIoError)
    }

    /// True for an empty file.
    pub fn is_empty(&self) -> Result<bool, HostIoError> {
        Ok(self.len()? == 0)
    }

    /// The raw semihosting handle (for the defmt logger).
    pub fn handle(&self) -> usize {
        self.handle
    }

    /// Reads the whole file into `buf`; returns its length, or an error if it does not fit.
    pub fn read_all(&mut self, buf: &mut [u8]) -> Result<usize, HostIoError> {
        let len = self.len()?;
        let dst = buf.get_mut(..len).ok_or(HostIoError)?;
        embedded_io::Read::read_exact(self, dst).map_err(|_| HostIoError)?;
        Ok(len)
    }
}

/// Writes `buf` to a raw handle; returns the bytes written.
pub fn write_handle(handle: usize, buf: &[u8]) -> Result<usize, HostIoError> {
    let block = [handle, buf.as_ptr() as usize, buf.len()];
    // SAFETY: SYS_WRITE takes {handle, pointer, length}; the host only reads `buf`.
    let left = unsafe { call(SYS_WRITE, block.as_ptr() as usize) };
    let left = usize::try_from(left).map_err(|_| HostIoError)?;
    buf.len().checked_sub(left).ok_or(HostIoError)
}

impl Drop for File {
    fn drop(&mut self) {
        let block = [self.handle];
        // SAFETY: SYS_CLOSE takes {handle}.
        unsafe {
            call(SYS_CLOSE, block.as_ptr() as usize);
        }
    }
}

impl ErrorType for File {
    type Error = HostIoError;
}

impl embedded_io::Read for File {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, HostIoError> {
        if buf.is_empty() {
            return Ok(0);
        }
        let block = [self.handle, buf.as_mut_ptr() as usize, buf.len()];
        // SAFETY: SYS_READ takes {handle, pointer, length} and writes at most `length` bytes.
        let left = unsafe { call(SYS_READ, block.as_ptr() as usize) };
        let left = usize::try_from(left).map_err(|_| HostIoError)?;
        buf.len().checked_sub(left).ok_or(HostIoError)
    }
}

impl embedded_io::Write for File {
    fn write(&mut self, buf: &[u8]) -> Result<usize, HostIoError> {
        if buf.is_empty() {
            return Ok(0);
        }
        match write_handle(self.handle, buf)? {
            0 => Err(HostIoError),
            n => Ok(n),
        }
    }
    fn flush(&mut self) -> Result<(), HostIoError> {
        Ok(())
    }
}
