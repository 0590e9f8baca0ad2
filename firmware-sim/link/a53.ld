/* fw-a53: QEMU `virt` with a Cortex-A53, RAM at 0x4000_0000 (512 MiB with -m 512M).
 *
 * The first 512 KiB of RAM are left to QEMU (it places the device tree there); the image
 * is loaded at 0x4008_0000. Everything else is one region: code, read-only data (the model
 * is read at boot into a .bss region), .data, .bss, then a fixed stack at the top of the
 * used memory. STACK_SIZE is the stack budget of firmware-sim/budgets.toml.
 */
ENTRY(_start)

STACK_SIZE = 256K;

MEMORY
{
  RAM (rwx) : ORIGIN = 0x40080000, LENGTH = 512M - 512K
}

SECTIONS
{
  .text : ALIGN(16)
  {
    KEEP(*(.text.boot))
    . = ALIGN(2048);
    KEEP(*(.text.vectors))
    *(.text .text.*)
  } > RAM

  .rodata : ALIGN(16)
  {
    *(.rodata .rodata.*)
  } > RAM

  .got : ALIGN(8) { *(.got .got.*) } > RAM

  .data : ALIGN(4096)
  {
    *(.data.pagetable)
    *(.data .data.*)
  } > RAM

  .bss (NOLOAD) : ALIGN(64)
  {
    __bss_start = .;
    *(.bss .bss.*)
    *(COMMON)
    . = ALIGN(16);
    __bss_end = .;
  } > RAM

  .stack (NOLOAD) : ALIGN(16)
  {
    __stack_bottom = .;
    . += STACK_SIZE;
    __stack_top = .;
  } > RAM

  /DISCARD/ : { *(.comment*) *(.note*) *(.eh_frame*) *(.eh_frame_hdr*) }
}

ASSERT(SIZEOF(.got) == 0, "dynamic relocations are not supported")
