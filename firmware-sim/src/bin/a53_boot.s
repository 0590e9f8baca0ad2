// Boot code of the bare-metal Cortex-A53 binaries (`fw-a53`, `kernels-a53`) on QEMU `virt`,
// included by each with `global_asm!(include_str!("a53_boot.s"))`: core 0 only; from EL3 or
// EL2 down to EL1 (AArch64, FP/SIMD on, counters readable); stack, vectors; .bss zeroed; the
// stack painted with 0xCC for the high-water mark; identity-mapped MMU (device memory below
// 1 GiB, normal write-back RAM from 0x4000_0000) with caches on and alignment checks off;
// then `a53_main` (never returns). Every CPU exception calls `a53_exception(kind, esr, elr,
// far)`. The symbols `__stack_top`, `__stack_bottom`, `__bss_start`, `__bss_end` come from
// link/a53.ld.
    .section .text.boot, "ax"
    .global _start
_start:
    mrs     x0, mpidr_el1
    and     x0, x0, #0xff
    cbnz    x0, 9f
    mrs     x0, CurrentEL
    lsr     x0, x0, #2
    cmp     x0, #3
    b.eq    3f
    cmp     x0, #2
    b.eq    2f
    b       1f
3:  // EL3 -> EL1: EL1 is AArch64 and non-secure.
    mov     x0, #(1 << 10) | (1 << 0)
    msr     scr_el3, x0
    mov     x0, #0x3c5
    msr     spsr_el3, x0
    adr     x0, 1f
    msr     elr_el3, x0
    eret
2:  // EL2 -> EL1: EL1 is AArch64, may use the counters.
    mov     x0, #(1 << 31)
    msr     hcr_el2, x0
    mov     x0, #3
    msr     cnthctl_el2, x0
    msr     cntvoff_el2, xzr
    mov     x0, #0x3c5
    msr     spsr_el2, x0
    adr     x0, 1f
    msr     elr_el2, x0
    eret
1:  // EL1.
    mov     x0, #(3 << 20)
    msr     cpacr_el1, x0
    isb
    ldr     x0, =__stack_top
    mov     sp, x0
    ldr     x0, =__vectors
    msr     vbar_el1, x0
    ldr     x0, =__bss_start
    ldr     x1, =__bss_end
4:  cmp     x0, x1
    b.hs    5f
    stp     xzr, xzr, [x0], #16
    b       4b
5:  ldr     x0, =__stack_bottom
    ldr     x1, =__stack_top
    ldr     x2, =0xCCCCCCCCCCCCCCCC
6:  cmp     x0, x1
    b.hs    7f
    stp     x2, x2, [x0], #16
    b       6b
7:  // MMU: MAIR attr0 = device nGnRnE, attr1 = normal write-back RW-allocate.
    mov     x0, #0xff00
    msr     mair_el1, x0
    // TCR: T0SZ = 25 (39-bit VA, level-1 start), inner/outer WB WA, inner shareable,
    // 4 KiB granule, TTBR1 walks disabled, 32-bit PA.
    ldr     x0, =(25 | (1 << 8) | (1 << 10) | (3 << 12) | (1 << 23))
    msr     tcr_el1, x0
    ldr     x0, =__pagetable
    msr     ttbr0_el1, x0
    dsb     sy
    tlbi    vmalle1
    dsb     sy
    isb
    mrs     x0, sctlr_el1
    orr     x0, x0, #(1 << 0)
    orr     x0, x0, #(1 << 2)
    orr     x0, x0, #(1 << 12)
    bic     x0, x0, #(1 << 1)       // A = 0: no alignment fault on Normal memory
    msr     sctlr_el1, x0
    isb
    bl      a53_main
9:  wfe
    b       9b

    .section .data.pagetable, "aw"
    .balign 4096
__pagetable:
    // 1 GiB blocks: 0x0000_0000 device (AttrIndx 0, AF, PXN|UXN), 0x4000_0000 normal
    // (AttrIndx 1, AF, inner shareable); the rest unmapped.
    .quad 0x0000000000000000 | (1 << 10) | (3 << 53) | 1
    .quad 0x0000000040000000 | (1 << 10) | (3 << 8) | (1 << 2) | 1
    .fill 510, 8, 0

    .section .text.vectors, "ax"
    .balign 2048
__vectors:
    .irp i, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15
    .balign 128
    mov     x0, #\i
    b       __exception
    .endr
__exception:
    mrs     x1, esr_el1
    mrs     x2, elr_el1
    mrs     x3, far_el1
    bl      a53_exception
    b       9b
