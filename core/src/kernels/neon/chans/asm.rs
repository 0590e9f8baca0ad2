//! The assembly row loops of [`super::Fast`] on aarch64: one `asm!` block per shape (8 or 16
//! input channels, z stride 1 or 2), each computing a whole output row (every block of 4
//! output channels x 4 outputs along z) with the 16 accumulators of a block in `v0..v15`
//! (LLVM spilled and shuffled them when the same loop was written with intrinsics), and
//! requantizing and storing each block as it completes. Their lane twin is `Fast::row_lanes`
//! (compiled on other hosts and tested against the reference); the assembly itself is checked
//! on the target by the QEMU frame comparison.
//!
//! One documented loop family: the shapes differ only in their per-row block (written once per
//! output channel, see [`per_channel`]). The driver (the same for every shape, [`row_loop`]):
//! per block of output channels `cb` (weights `[row][co][reg]` of 16 bytes, read in order; the
//! requantization vectors [`super::RqV`]) and per block of 4 outputs along z (the activations
//! `zstep` bytes further on in every row), 16 zeroed accumulators, the shape's body once per
//! input row, then the
//! epilogue: `addp` sums each output's lanes into 4 vectors of the 4 channels, one per z
//! (`sqadd` of the folded bias), gemmlowp's requantization on whole vectors (`sqshl`,
//! `sqrdmulh`, the sign fixup, `srshl`), `sqadd` of the output zero point, saturating narrows
//! to bytes (the clamp at 127), `smax` with the lower clamp, a 4 x 4 byte transpose (`tbl`)
//! and one 4-byte store per channel.

/// The 16 accumulators of a block, one output channel (4 outputs along z) at a time: the
/// shape's `$channel` block four times, as one template string (lines joined by `\n`, as
/// `asm!` joins its template pieces).
macro_rules! per_channel {
    ($channel:ident) => {
        concat!(
            $channel!(0, 1, 2, 3),
            "\n",
            $channel!(4, 5, 6, 7),
            "\n",
            $channel!(8, 9, 10, 11),
            "\n",
            $channel!(12, 13, 14, 15),
        )
    };
}

/// [`per_channel`] for shapes whose block covers two output channels (one weight load of four
/// registers): the shape's `$channels` block twice.
macro_rules! per_channel_pair {
    ($channels:ident) => {
        concat!(
            $channels!(0, 1, 2, 3, 4, 5, 6, 7),
            "\n",
            $channels!(8, 9, 10, 11, 12, 13, 14, 15),
        )
    };
}

/// The row loop of one shape: `$body` is the per-input-row code (it reads the row's
/// activations at `{row}` and the weights at `{wp}`, post-incremented, and accumulates into
/// `v0..v15`, v(4 c + z) for channel `c` and output `z` of the block, using `v16..v29`):
/// template strings, the per-channel part written once by the shape's block macro
/// ([`per_channel`]).
macro_rules! row_loop {
    // Two input rows per step (`$pair`: the second row at `{row2}`, `v0..v31` but the
    // accumulators free), then `$body` for the last row of an odd count. (This arm comes first:
    // an `expr` fragment that fails to parse `pairs [..]` would not fall through.)
    ($(#[$doc:meta])* $name:ident, pairs [$($pair:expr,)*], $($body:expr,)*) => {
        row_loop!(@impl $(#[$doc])* $name, [
            "mov {rp}, {rows}",
            "mov {wp}, {w}",
            "lsr {n}, {nrow}, #1",
            "cbz {n}, 4f",
            "1:",
            "ldr {row}, [{rp}], #8",
            "add {row}, {row}, {zoff}",
            "ldr {row2}, [{rp}], #8",
            "add {row2}, {row2}, {zoff}",
            $($pair,)*
            "subs {n}, {n}, #1",
            "b.ne 1b",
            "4:",
            "tbz {nrow}, #0, 5f",
            "ldr {row}, [{rp}], #8",
            "add {row}, {row}, {zoff}",
            $($body,)*
            "5:",
        ]);
    };
    // One input row per step.
    ($(#[$doc:meta])* $name:ident, $($body:expr,)*) => {
        row_loop!(@impl $(#[$doc])* $name, [
            "mov {rp}, {rows}",
            "mov {n}, {nrow}",
            "mov {wp}, {w}",
            "1:",
            "ldr {row}, [{rp}], #8",
            "add {row}, {row}, {zoff}",
            $($body,)*
            "subs {n}, {n}, #1",
            "b.ne 1b",
        ]);
    };
    (@impl $(#[$doc:meta])* $name:ident, [$($rows:expr,)*]) => {
        $(#[$doc])*
        ///
        /// # Safety
        ///
        /// With `a` = [`super::RowArgs`]: `a.nrow`, `a.ncb`, `a.nzb` at least 1; every
        /// `a.rows[..nrow]` pointer plus `zoff + zb * zstep` (`zb < nzb`) has the body's
        /// activation bytes readable; `a.w` has `ncb * nrow * 4 * regs * 16` readable bytes,
        /// `a.rq` `ncb` entries; `a.out + cb * 4 * chan_len + c * chan_len + 4 zb` (`c < 4`)
        /// 4 writable bytes each.
        pub(super) unsafe fn $name(a: &super::RowArgs) {
            // SAFETY: the caller guarantees the reads (rows, weights, constants) and the
            // writes (out) are in bounds; the asm touches no other memory and declares every
            // register it uses.
            unsafe {
                core::arch::asm!(
                    "// voxel step {vs}, second row {row2}",
                    "2:",
                    "mov {zc}, {nzb}",
                    "mov {zoff}, {zoff0}",
                    "mov {optr}, {out}",
                    "3:",
                    "movi v0.16b, #0",
                    "movi v1.16b, #0",
                    "movi v2.16b, #0",
                    "movi v3.16b, #0",
                    "movi v4.16b, #0",
                    "movi v5.16b, #0",
                    "movi v6.16b, #0",
                    "movi v7.16b, #0",
                    "movi v8.16b, #0",
                    "movi v9.16b, #0",
                    "movi v10.16b, #0",
                    "movi v11.16b, #0",
                    "movi v12.16b, #0",
                    "movi v13.16b, #0",
                    "movi v14.16b, #0",
                    "movi v15.16b, #0",
                    $($rows,)*
                    "addp v16.4s, v0.4s, v4.4s",
                    "addp v17.4s, v8.4s, v12.4s",
                    "addp v18.4s, v1.4s, v5.4s",
                    "addp v19.4s, v9.4s, v13.4s",
                    "addp v20.4s, v2.4s, v6.4s",
                    "addp v21.4s, v10.4s, v14.4s",
                    "addp v22.4s, v3.4s, v7.4s",
                    "addp v23.4s, v11.4s, v15.4s",
                    "addp v0.4s, v16.4s, v17.4s",
                    "addp v1.4s, v18.4s, v19.4s",
                    "addp v2.4s, v20.4s, v21.4s",
                    "addp v3.4s, v22.4s, v23.4s",
                    "mov {row}, {rq}",
                    "ld1 {{v16.4s, v17.4s, v18.4s, v19.4s}}, [{row}], #64",
                    "ld1 {{v20.4s, v21.4s}}, [{row}]",
                    "sqadd v0.4s, v0.4s, v16.4s",
                    "sqadd v1.4s, v1.4s, v16.4s",
                    "sqadd v2.4s, v2.4s, v16.4s",
                    "sqadd v3.4s, v3.4s, v16.4s",
                    "sqshl v0.4s, v0.4s, v17.4s",
                    "sqshl v1.4s, v1.4s, v17.4s",
                    "sqshl v2.4s, v2.4s, v17.4s",
                    "sqshl v3.4s, v3.4s, v17.4s",
                    "sqrdmulh v0.4s, v0.4s, v18.4s",
                    "sqrdmulh v1.4s, v1.4s, v18.4s",
                    "sqrdmulh v2.4s, v2.4s, v18.4s",
                    "sqrdmulh v3.4s, v3.4s, v18.4s",
                    "and v4.16b, v0.16b, v19.16b",
                    "and v5.16b, v1.16b, v19.16b",
                    "and v6.16b, v2.16b, v19.16b",
                    "and v7.16b, v3.16b, v19.16b",
                    "sshr v4.4s, v4.4s, #31",
                    "sshr v5.4s, v5.4s, #31",
                    "sshr v6.4s, v6.4s, #31",
                    "sshr v7.4s, v7.4s, #31",
                    "sqadd v0.4s, v0.4s, v4.4s",
                    "sqadd v1.4s, v1.4s, v5.4s",
                    "sqadd v2.4s, v2.4s, v6.4s",
                    "sqadd v3.4s, v3.4s, v7.4s",
                    "srshl v0.4s, v0.4s, v19.4s",
                    "srshl v1.4s, v1.4s, v19.4s",
                    "srshl v2.4s, v2.4s, v19.4s",
                    "srshl v3.4s, v3.4s, v19.4s",
                    "sqadd v0.4s, v0.4s, v20.4s",
                    "sqadd v1.4s, v1.4s, v20.4s",
                    "sqadd v2.4s, v2.4s, v20.4s",
                    "sqadd v3.4s, v3.4s, v20.4s",
                    "sqxtn v0.4h, v0.4s",
                    "sqxtn2 v0.8h, v1.4s",
                    "sqxtn v2.4h, v2.4s",
                    "sqxtn2 v2.8h, v3.4s",
                    "sqxtn v0.8b, v0.8h",
                    "sqxtn2 v0.16b, v2.8h",
                    "smax v0.16b, v0.16b, v21.16b",
                    "ld1 {{v31.16b}}, [{idx}]",
                    "tbl v0.16b, {{v0.16b}}, v31.16b",
                    "mov {row}, {optr}",
                    "st1 {{v0.s}}[0], [{row}], {chan}",
                    "st1 {{v0.s}}[1], [{row}], {chan}",
                    "st1 {{v0.s}}[2], [{row}], {chan}",
                    "st1 {{v0.s}}[3], [{row}]",
                    "add {optr}, {optr}, #4",
                    "add {zoff}, {zoff}, {zstep}",
                    "subs {zc}, {zc}, #1",
                    "b.ne 3b",
                    "mov {w}, {wp}",
                    "add {rq}, {rq}, #96",
                    "add {out}, {out}, {chan}, lsl #2",
                    "subs {ncb}, {ncb}, #1",
                    "b.ne 2b",
                    idx = in(reg) super::TRANSPOSE4.as_ptr(),
                    rows = in(reg) a.rows.as_ptr(),
                    nrow = in(reg) a.nrow,
                    w = inout(reg) a.w => _,
                    rq = inout(reg) a.rq => _,
                    out = inout(reg) a.out => _,
                    chan = in(reg) a.chan_len,
                    ncb = inout(reg) a.ncb => _,
                    nzb = in(reg) a.nzb,
                    zoff0 = in(reg) a.zoff,
                    zstep = in(reg) a.zstep,
                    vs = in(reg) a.vstep,
                    zc = out(reg) _,
                    zoff = out(reg) _,
                    optr = out(reg) _,
                    rp = out(reg) _,
                    n = out(reg) _,
                    wp = out(reg) _,
                    row = out(reg) _,
                    row2 = out(reg) _,
                    out("v0") _, out("v1") _, out("v2") _, out("v3") _,
                    out("v4") _, out("v5") _, out("v6") _, out("v7") _,
                    out("v8") _, out("v9") _, out("v10") _, out("v11") _,
                    out("v12") _, out("v13") _, out("v14") _, out("v15") _,
                    out("v16") _, out("v17") _, out("v18") _, out("v19") _,
                    out("v20") _, out("v21") _, out("v22") _, out("v23") _,
                    out("v24") _, out("v25") _, out("v26") _, out("v27") _,
                    out("v28") _, out("v29") _, out("v30") _, out("v31") _,
                    options(nostack)
                );
            }
        }
    };
}

/// One output channel of `rows8_s1`'s two-row step: its weights, then the accumulators
/// `v$a0..v$a3` of its 4 outputs along z.
#[rustfmt::skip]
macro_rules! rows8_s1_pair {
    ($a0:literal, $a1:literal, $a2:literal, $a3:literal) => {
        concat!(
            "ld1 {{v26.16b, v27.16b, v28.16b, v29.16b}}, [{wp}], #64\n",
            "smull v30.8h, v16.8b, v26.8b\n",
            "smlal2 v30.8h, v16.16b, v26.16b\n",
            "sadalp v", $a0, ".4s, v30.8h\n",
            "smull v30.8h, v21.8b, v28.8b\n",
            "smlal2 v30.8h, v21.16b, v28.16b\n",
            "sadalp v", $a0, ".4s, v30.8h\n",
            "smull v31.8h, v17.8b, v27.8b\n",
            "smlal v31.8h, v22.8b, v29.8b\n",
            "sadalp v", $a0, ".4s, v31.8h\n",
            "smull v30.8h, v19.8b, v26.8b\n",
            "smlal2 v30.8h, v19.16b, v26.16b\n",
            "sadalp v", $a1, ".4s, v30.8h\n",
            "smull v30.8h, v24.8b, v28.8b\n",
            "smlal2 v30.8h, v24.16b, v28.16b\n",
            "sadalp v", $a1, ".4s, v30.8h\n",
            "smull2 v31.8h, v17.16b, v27.16b\n",
            "smlal2 v31.8h, v22.16b, v29.16b\n",
            "sadalp v", $a1, ".4s, v31.8h\n",
            "smull v30.8h, v17.8b, v26.8b\n",
            "smlal2 v30.8h, v17.16b, v26.16b\n",
            "sadalp v", $a2, ".4s, v30.8h\n",
            "smull v30.8h, v22.8b, v28.8b\n",
            "smlal2 v30.8h, v22.16b, v28.16b\n",
            "sadalp v", $a2, ".4s, v30.8h\n",
            "smull v31.8h, v18.8b, v27.8b\n",
            "smlal v31.8h, v23.8b, v29.8b\n",
            "sadalp v", $a2, ".4s, v31.8h\n",
            "smull v30.8h, v20.8b, v26.8b\n",
            "smlal2 v30.8h, v20.16b, v26.16b\n",
            "sadalp v", $a3, ".4s, v30.8h\n",
            "smull v30.8h, v25.8b, v28.8b\n",
            "smlal2 v30.8h, v25.16b, v28.16b\n",
            "sadalp v", $a3, ".4s, v30.8h\n",
            "smull2 v31.8h, v18.16b, v27.16b\n",
            "smlal2 v31.8h, v23.16b, v29.16b\n",
            "sadalp v", $a3, ".4s, v31.8h",
        )
    };
}

/// One output channel of `rows8_s1`'s one-row step: its weights, then the accumulators
/// `v$a0..v$a3` of its 4 outputs along z.
#[rustfmt::skip]
macro_rules! rows8_s1_row {
    ($a0:literal, $a1:literal, $a2:literal, $a3:literal) => {
        concat!(
            "ld1 {{v21.16b, v22.16b}}, [{wp}], #32\n",
            "smull v23.8h, v16.8b, v21.8b\n",
            "smlal2 v23.8h, v16.16b, v21.16b\n",
            "smull v24.8h, v17.8b, v22.8b\n",
            "sadalp v", $a0, ".4s, v23.8h\n",
            "sadalp v", $a0, ".4s, v24.8h\n",
            "smull v25.8h, v19.8b, v21.8b\n",
            "smlal2 v25.8h, v19.16b, v21.16b\n",
            "smull2 v26.8h, v17.16b, v22.16b\n",
            "sadalp v", $a1, ".4s, v25.8h\n",
            "sadalp v", $a1, ".4s, v26.8h\n",
            "smull v23.8h, v17.8b, v21.8b\n",
            "smlal2 v23.8h, v17.16b, v21.16b\n",
            "smull v24.8h, v18.8b, v22.8b\n",
            "sadalp v", $a2, ".4s, v23.8h\n",
            "sadalp v", $a2, ".4s, v24.8h\n",
            "smull v25.8h, v20.8b, v21.8b\n",
            "smlal2 v25.8h, v20.16b, v21.16b\n",
            "smull2 v26.8h, v18.16b, v22.16b\n",
            "sadalp v", $a3, ".4s, v25.8h\n",
            "sadalp v", $a3, ".4s, v26.8h",
        )
    };
}

row_loop!(
    /// 8 input channels, z stride 1: the row's 48 activation bytes (voxels `z0..z0 + 6`) are one
    /// `ld1` of three registers (the windows `(1, 2)` and `(3, 4)` by `ext`), each output
    /// channel's 2 weight vectors (`[kz0 | kz1]`, `[kz2 | kz2]`) one `ld1` of two; per output
    /// `smull` + `smlal2` + `smull(2)` + 2 `sadalp` (the products of `Fast::rows8_lanes`, in the
    /// same order).
    rows8_s1,
    pairs [
        "ld1 {{v16.16b, v17.16b, v18.16b}}, [{row}]",
        "ext v19.16b, v16.16b, v17.16b, #8",
        "ext v20.16b, v17.16b, v18.16b, #8",
        "ld1 {{v21.16b, v22.16b, v23.16b}}, [{row2}]",
        "ext v24.16b, v21.16b, v22.16b, #8",
        "ext v25.16b, v22.16b, v23.16b, #8",
        per_channel!(rows8_s1_pair),
    ],
    "ld1 {{v16.16b, v17.16b, v18.16b}}, [{row}]",
    "ext v19.16b, v16.16b, v17.16b, #8",
    "ext v20.16b, v17.16b, v18.16b, #8",
    per_channel!(rows8_s1_row),
);

/// One output channel of `rows8_s2`'s two-row step: its weights, then the accumulators
/// `v$a0..v$a3` of its 4 outputs along z.
#[rustfmt::skip]
macro_rules! rows8_s2_pair {
    ($a0:literal, $a1:literal, $a2:literal, $a3:literal) => {
        concat!(
            "ld1 {{v26.16b, v27.16b, v28.16b, v29.16b}}, [{wp}], #64\n",
            "smull v30.8h, v16.8b, v26.8b\n",
            "smlal2 v30.8h, v16.16b, v26.16b\n",
            "sadalp v", $a0, ".4s, v30.8h\n",
            "smull v30.8h, v21.8b, v28.8b\n",
            "smlal2 v30.8h, v21.16b, v28.16b\n",
            "sadalp v", $a0, ".4s, v30.8h\n",
            "smull v31.8h, v17.8b, v27.8b\n",
            "smlal v31.8h, v22.8b, v29.8b\n",
            "sadalp v", $a0, ".4s, v31.8h\n",
            "smull v30.8h, v17.8b, v26.8b\n",
            "smlal2 v30.8h, v17.16b, v26.16b\n",
            "sadalp v", $a1, ".4s, v30.8h\n",
            "smull v30.8h, v22.8b, v28.8b\n",
            "smlal2 v30.8h, v22.16b, v28.16b\n",
            "sadalp v", $a1, ".4s, v30.8h\n",
            "smull v31.8h, v18.8b, v27.8b\n",
            "smlal v31.8h, v23.8b, v29.8b\n",
            "sadalp v", $a1, ".4s, v31.8h\n",
            "smull v30.8h, v18.8b, v26.8b\n",
            "smlal2 v30.8h, v18.16b, v26.16b\n",
            "sadalp v", $a2, ".4s, v30.8h\n",
            "smull v30.8h, v23.8b, v28.8b\n",
            "smlal2 v30.8h, v23.16b, v28.16b\n",
            "sadalp v", $a2, ".4s, v30.8h\n",
            "smull v31.8h, v19.8b, v27.8b\n",
            "smlal v31.8h, v24.8b, v29.8b\n",
            "sadalp v", $a2, ".4s, v31.8h\n",
            "smull v30.8h, v19.8b, v26.8b\n",
            "smlal2 v30.8h, v19.16b, v26.16b\n",
            "sadalp v", $a3, ".4s, v30.8h\n",
            "smull v30.8h, v24.8b, v28.8b\n",
            "smlal2 v30.8h, v24.16b, v28.16b\n",
            "sadalp v", $a3, ".4s, v30.8h\n",
            "smull v31.8h, v20.8b, v27.8b\n",
            "smlal v31.8h, v25.8b, v29.8b\n",
            "sadalp v", $a3, ".4s, v31.8h",
        )
    };
}

/// One output channel of `rows8_s2`'s one-row step: its weights, then the accumulators
/// `v$a0..v$a3` of its 4 outputs along z.
#[rustfmt::skip]
macro_rules! rows8_s2_row {
    ($a0:literal, $a1:literal, $a2:literal, $a3:literal) => {
        concat!(
            "ld1 {{v21.16b, v22.16b}}, [{wp}], #32\n",
            "smull v23.8h, v16.8b, v21.8b\n",
            "smlal2 v23.8h, v16.16b, v21.16b\n",
            "smull v24.8h, v17.8b, v22.8b\n",
            "sadalp v", $a0, ".4s, v23.8h\n",
            "sadalp v", $a0, ".4s, v24.8h\n",
            "smull v25.8h, v17.8b, v21.8b\n",
            "smlal2 v25.8h, v17.16b, v21.16b\n",
            "smull v26.8h, v18.8b, v22.8b\n",
            "sadalp v", $a1, ".4s, v25.8h\n",
            "sadalp v", $a1, ".4s, v26.8h\n",
            "smull v23.8h, v18.8b, v21.8b\n",
            "smlal2 v23.8h, v18.16b, v21.16b\n",
            "smull v24.8h, v19.8b, v22.8b\n",
            "sadalp v", $a2, ".4s, v23.8h\n",
            "sadalp v", $a2, ".4s, v24.8h\n",
            "smull v25.8h, v19.8b, v21.8b\n",
            "smlal2 v25.8h, v19.16b, v21.16b\n",
            "smull v26.8h, v20.8b, v22.8b\n",
            "sadalp v", $a3, ".4s, v25.8h\n",
            "sadalp v", $a3, ".4s, v26.8h",
        )
    };
}

row_loop!(
    /// 8 input channels, z stride 2: the row's 80 activation bytes are `ld1` of four registers
    /// and one; output z reads `v[z]` and the low half of `v[z + 1]`.
    rows8_s2,
    pairs [
        "ld1 {{v16.16b, v17.16b, v18.16b, v19.16b}}, [{row}], #64",
        "ld1 {{v20.16b}}, [{row}]",
        "ld1 {{v21.16b, v22.16b, v23.16b, v24.16b}}, [{row2}], #64",
        "ld1 {{v25.16b}}, [{row2}]",
        per_channel!(rows8_s2_pair),
    ],
    "ld1 {{v16.16b, v17.16b, v18.16b, v19.16b}}, [{row}], #64",
    "ld1 {{v20.16b}}, [{row}]",
    per_channel!(rows8_s2_row),
);

/// One output channel of `rows16_s1`'s one-row step: its weights, then the accumulators
/// `v$a0..v$a3` of its 4 outputs along z.
#[rustfmt::skip]
macro_rules! rows16_s1_row {
    ($a0:literal, $a1:literal, $a2:literal, $a3:literal) => {
        concat!(
            "ld1 {{v25.16b, v26.16b, v27.16b}}, [{wp}], #48\n",
            "smull v28.8h, v16.8b, v25.8b\n",
            "smlal2 v28.8h, v16.16b, v25.16b\n",
            "sadalp v", $a0, ".4s, v28.8h\n",
            "smull v29.8h, v17.8b, v26.8b\n",
            "smlal2 v29.8h, v17.16b, v26.16b\n",
            "sadalp v", $a0, ".4s, v29.8h\n",
            "smull v28.8h, v18.8b, v27.8b\n",
            "smlal2 v28.8h, v18.16b, v27.16b\n",
            "sadalp v", $a0, ".4s, v28.8h\n",
            "smull v29.8h, v17.8b, v25.8b\n",
            "smlal2 v29.8h, v17.16b, v25.16b\n",
            "sadalp v", $a1, ".4s, v29.8h\n",
            "smull v28.8h, v18.8b, v26.8b\n",
            "smlal2 v28.8h, v18.16b, v26.16b\n",
            "sadalp v", $a1, ".4s, v28.8h\n",
            "smull v29.8h, v19.8b, v27.8b\n",
            "smlal2 v29.8h, v19.16b, v27.16b\n",
            "sadalp v", $a1, ".4s, v29.8h\n",
            "smull v28.8h, v18.8b, v25.8b\n",
            "smlal2 v28.8h, v18.16b, v25.16b\n",
            "sadalp v", $a2, ".4s, v28.8h\n",
            "smull v29.8h, v19.8b, v26.8b\n",
            "smlal2 v29.8h, v19.16b, v26.16b\n",
            "sadalp v", $a2, ".4s, v29.8h\n",
            "smull v28.8h, v20.8b, v27.8b\n",
            "smlal2 v28.8h, v20.16b, v27.16b\n",
            "sadalp v", $a2, ".4s, v28.8h\n",
            "smull v29.8h, v19.8b, v25.8b\n",
            "smlal2 v29.8h, v19.16b, v25.16b\n",
            "sadalp v", $a3, ".4s, v29.8h\n",
            "smull v28.8h, v20.8b, v26.8b\n",
            "smlal2 v28.8h, v20.16b, v26.16b\n",
            "sadalp v", $a3, ".4s, v28.8h\n",
            "smull v29.8h, v21.8b, v27.8b\n",
            "smlal2 v29.8h, v21.16b, v27.16b\n",
            "sadalp v", $a3, ".4s, v29.8h",
        )
    };
}

row_loop!(
    /// 16 input channels, z stride 1: the row's 6 voxels are `ld1` of four registers and two;
    /// output z reads voxels `z..z + 3`, each `smull` + `smlal2` + `sadalp` against its tap's
    /// weight vector.
    rows16_s1,
    "ld1 {{v16.16b, v17.16b, v18.16b, v19.16b}}, [{row}], #64",
    "ld1 {{v20.16b, v21.16b}}, [{row}]",
    per_channel!(rows16_s1_row),
);

/// One output channel of `rows16_s2`'s one-row step: its weights, then the accumulators
/// `v$a0..v$a3` of its 4 outputs along z.
#[rustfmt::skip]
macro_rules! rows16_s2_row {
    ($a0:literal, $a1:literal, $a2:literal, $a3:literal) => {
        concat!(
            "ld1 {{v25.16b, v26.16b, v27.16b}}, [{wp}], #48\n",
            "smull v28.8h, v16.8b, v25.8b\n",
            "smlal2 v28.8h, v16.16b, v25.16b\n",
            "sadalp v", $a0, ".4s, v28.8h\n",
            "smull v29.8h, v17.8b, v26.8b\n",
            "smlal2 v29.8h, v17.16b, v26.16b\n",
            "sadalp v", $a0, ".4s, v29.8h\n",
            "smull v28.8h, v18.8b, v27.8b\n",
            "smlal2 v28.8h, v18.16b, v27.16b\n",
            "sadalp v", $a0, ".4s, v28.8h\n",
            "smull v29.8h, v18.8b, v25.8b\n",
            "smlal2 v29.8h, v18.16b, v25.16b\n",
            "sadalp v", $a1, ".4s, v29.8h\n",
            "smull v28.8h, v19.8b, v26.8b\n",
            "smlal2 v28.8h, v19.16b, v26.16b\n",
            "sadalp v", $a1, ".4s, v28.8h\n",
            "smull v29.8h, v20.8b, v27.8b\n",
            "smlal2 v29.8h, v20.16b, v27.16b\n",
            "sadalp v", $a1, ".4s, v29.8h\n",
            "smull v28.8h, v20.8b, v25.8b\n",
            "smlal2 v28.8h, v20.16b, v25.16b\n",
            "sadalp v", $a2, ".4s, v28.8h\n",
            "smull v29.8h, v21.8b, v26.8b\n",
            "smlal2 v29.8h, v21.16b, v26.16b\n",
            "sadalp v", $a2, ".4s, v29.8h\n",
            "smull v28.8h, v22.8b, v27.8b\n",
            "smlal2 v28.8h, v22.16b, v27.16b\n",
            "sadalp v", $a2, ".4s, v28.8h\n",
            "smull v29.8h, v22.8b, v25.8b\n",
            "smlal2 v29.8h, v22.16b, v25.16b\n",
            "sadalp v", $a3, ".4s, v29.8h\n",
            "smull v28.8h, v23.8b, v26.8b\n",
            "smlal2 v28.8h, v23.16b, v26.16b\n",
            "sadalp v", $a3, ".4s, v28.8h\n",
            "smull v29.8h, v24.8b, v27.8b\n",
            "smlal2 v29.8h, v24.16b, v27.16b\n",
            "sadalp v", $a3, ".4s, v29.8h",
        )
    };
}

row_loop!(
    /// 16 input channels, z stride 2: 9 voxels per row, output z reads voxels `2z..2z + 3`.
    rows16_s2,
    "ld1 {{v16.16b, v17.16b, v18.16b, v19.16b}}, [{row}], #64",
    "ld1 {{v20.16b, v21.16b, v22.16b, v23.16b}}, [{row}], #64",
    "ld1 {{v24.16b}}, [{row}]",
    per_channel!(rows16_s2_row),
);

/// Two output channels of `rows32_s1`'s (and `rows32`'s) one-row step: their weights, then the
/// accumulators `v$a0..v$a7` of their 4 outputs along z each (the same products; the shapes
/// differ in how they load the row's 4 voxels).
#[rustfmt::skip]
macro_rules! rows32_s1_row {
    ($a0:literal, $a1:literal, $a2:literal, $a3:literal, $a4:literal, $a5:literal, $a6:literal, $a7:literal) => {
        concat!(
            "ld1 {{v24.16b, v25.16b, v26.16b, v27.16b}}, [{wp}], #64\n",
            "smull v28.8h, v16.8b, v24.8b\n",
            "smlal2 v28.8h, v16.16b, v24.16b\n",
            "smull v29.8h, v17.8b, v25.8b\n",
            "smlal2 v29.8h, v17.16b, v25.16b\n",
            "sadalp v", $a0, ".4s, v28.8h\n",
            "sadalp v", $a0, ".4s, v29.8h\n",
            "smull v28.8h, v18.8b, v24.8b\n",
            "smlal2 v28.8h, v18.16b, v24.16b\n",
            "smull v29.8h, v19.8b, v25.8b\n",
            "smlal2 v29.8h, v19.16b, v25.16b\n",
            "sadalp v", $a1, ".4s, v28.8h\n",
            "sadalp v", $a1, ".4s, v29.8h\n",
            "smull v28.8h, v20.8b, v24.8b\n",
            "smlal2 v28.8h, v20.16b, v24.16b\n",
            "smull v29.8h, v21.8b, v25.8b\n",
            "smlal2 v29.8h, v21.16b, v25.16b\n",
            "sadalp v", $a2, ".4s, v28.8h\n",
            "sadalp v", $a2, ".4s, v29.8h\n",
            "smull v28.8h, v22.8b, v24.8b\n",
            "smlal2 v28.8h, v22.16b, v24.16b\n",
            "smull v29.8h, v23.8b, v25.8b\n",
            "smlal2 v29.8h, v23.16b, v25.16b\n",
            "sadalp v", $a3, ".4s, v28.8h\n",
            "sadalp v", $a3, ".4s, v29.8h\n",
            "smull v28.8h, v16.8b, v26.8b\n",
            "smlal2 v28.8h, v16.16b, v26.16b\n",
            "smull v29.8h, v17.8b, v27.8b\n",
            "smlal2 v29.8h, v17.16b, v27.16b\n",
            "sadalp v", $a4, ".4s, v28.8h\n",
            "sadalp v", $a4, ".4s, v29.8h\n",
            "smull v28.8h, v18.8b, v26.8b\n",
            "smlal2 v28.8h, v18.16b, v26.16b\n",
            "smull v29.8h, v19.8b, v27.8b\n",
            "smlal2 v29.8h, v19.16b, v27.16b\n",
            "sadalp v", $a5, ".4s, v28.8h\n",
            "sadalp v", $a5, ".4s, v29.8h\n",
            "smull v28.8h, v20.8b, v26.8b\n",
            "smlal2 v28.8h, v20.16b, v26.16b\n",
            "smull v29.8h, v21.8b, v27.8b\n",
            "smlal2 v29.8h, v21.16b, v27.16b\n",
            "sadalp v", $a6, ".4s, v28.8h\n",
            "sadalp v", $a6, ".4s, v29.8h\n",
            "smull v28.8h, v22.8b, v26.8b\n",
            "smlal2 v28.8h, v22.16b, v26.16b\n",
            "smull v29.8h, v23.8b, v27.8b\n",
            "smlal2 v29.8h, v23.16b, v27.16b\n",
            "sadalp v", $a7, ".4s, v28.8h\n",
            "sadalp v", $a7, ".4s, v29.8h",
        )
    };
}

row_loop!(
    /// 32 input channels, z stride 1, any dilation: every z tap of an input row is a row of
    /// the loop (the caller's pointers step by the dilation); its 4 voxels of the block's
    /// outputs are `ld1` of four registers and four, each channel's 2 weight vectors half of
    /// an `ld1` of four; per output `smull` + `smlal2` per half, 2 `sadalp`.
    rows32_s1,
    "ld1 {{v16.16b, v17.16b, v18.16b, v19.16b}}, [{row}], #64",
    "ld1 {{v20.16b, v21.16b, v22.16b, v23.16b}}, [{row}]",
    per_channel_pair!(rows32_s1_row),
);

row_loop!(
    /// 32 input channels, any z stride and dilation: as [`rows32_s1`], the block's 4 voxels
    /// by 4 `ld1` of two registers `{vs}` bytes apart.
    rows32,
    "ld1 {{v16.16b, v17.16b}}, [{row}], {vs}",
    "ld1 {{v18.16b, v19.16b}}, [{row}], {vs}",
    "ld1 {{v20.16b, v21.16b}}, [{row}], {vs}",
    "ld1 {{v22.16b, v23.16b}}, [{row}], {vs}",
    per_channel_pair!(rows32_s1_row),
);

/// Two output channels of `rows24`'s one-row step: their weights, then the accumulators
/// `v$a0..v$a7` of their 4 outputs along z each.
#[rustfmt::skip]
macro_rules! rows24_row {
    ($a0:literal, $a1:literal, $a2:literal, $a3:literal, $a4:literal, $a5:literal, $a6:literal, $a7:literal) => {
        concat!(
            "ld1 {{v24.16b, v25.16b, v26.16b, v27.16b}}, [{wp}], #64\n",
            "smull v28.8h, v16.8b, v24.8b\n",
            "smlal2 v28.8h, v16.16b, v24.16b\n",
            "smull v29.8h, v17.8b, v25.8b\n",
            "sadalp v", $a0, ".4s, v28.8h\n",
            "sadalp v", $a0, ".4s, v29.8h\n",
            "smull v28.8h, v18.8b, v24.8b\n",
            "smlal2 v28.8h, v18.16b, v24.16b\n",
            "smull v29.8h, v19.8b, v25.8b\n",
            "sadalp v", $a1, ".4s, v28.8h\n",
            "sadalp v", $a1, ".4s, v29.8h\n",
            "smull v28.8h, v20.8b, v24.8b\n",
            "smlal2 v28.8h, v20.16b, v24.16b\n",
            "smull v29.8h, v21.8b, v25.8b\n",
            "sadalp v", $a2, ".4s, v28.8h\n",
            "sadalp v", $a2, ".4s, v29.8h\n",
            "smull v28.8h, v22.8b, v24.8b\n",
            "smlal2 v28.8h, v22.16b, v24.16b\n",
            "smull v29.8h, v23.8b, v25.8b\n",
            "sadalp v", $a3, ".4s, v28.8h\n",
            "sadalp v", $a3, ".4s, v29.8h\n",
            "smull v28.8h, v16.8b, v26.8b\n",
            "smlal2 v28.8h, v16.16b, v26.16b\n",
            "smull v29.8h, v17.8b, v27.8b\n",
            "sadalp v", $a4, ".4s, v28.8h\n",
            "sadalp v", $a4, ".4s, v29.8h\n",
            "smull v28.8h, v18.8b, v26.8b\n",
            "smlal2 v28.8h, v18.16b, v26.16b\n",
            "smull v29.8h, v19.8b, v27.8b\n",
            "sadalp v", $a5, ".4s, v28.8h\n",
            "sadalp v", $a5, ".4s, v29.8h\n",
            "smull v28.8h, v20.8b, v26.8b\n",
            "smlal2 v28.8h, v20.16b, v26.16b\n",
            "smull v29.8h, v21.8b, v27.8b\n",
            "sadalp v", $a6, ".4s, v28.8h\n",
            "sadalp v", $a6, ".4s, v29.8h\n",
            "smull v28.8h, v22.8b, v26.8b\n",
            "smlal2 v28.8h, v22.16b, v26.16b\n",
            "smull v29.8h, v23.8b, v27.8b\n",
            "sadalp v", $a7, ".4s, v28.8h\n",
            "sadalp v", $a7, ".4s, v29.8h",
        )
    };
}

row_loop!(
    /// 24 input channels, any z stride and dilation: as [`rows32`], each voxel's 24 bytes the
    /// first 16 and the low half of the next 16 (the weights of channels 16..24 in both halves
    /// of the channel's second vector), `smull` + `smlal2` + `smull` + 2 `sadalp` per output.
    rows24,
    "ld1 {{v16.16b, v17.16b}}, [{row}], {vs}",
    "ld1 {{v18.16b, v19.16b}}, [{row}], {vs}",
    "ld1 {{v20.16b, v21.16b}}, [{row}], {vs}",
    "ld1 {{v22.16b, v23.16b}}, [{row}], {vs}",
    per_channel_pair!(rows24_row),
);
