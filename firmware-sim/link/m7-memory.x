/* fw-m7: QEMU mps2-an500 (Cortex-M7 FPGA image AN500).
 *   0x0000_0000  4 MiB  SSRAM1, the code memory ("flash"; QEMU loads the ELF here)
 *   0x2000_0000  4 MiB  SSRAM2/3, data RAM: .data, .bss, the arena, the stack
 *   0x6000_0000 16 MiB  PSRAM, external: the model and the frame receive buffers
 * cortex-m-rt puts the stack at the top of RAM, growing down to the end of .bss/.uninit;
 * `paint-stack` paints that whole gap, and the budget test requires STACK_RESERVE of it.
 */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
  PSRAM : ORIGIN = 0x60000000, LENGTH = 16M
}

STACK_RESERVE = 64K;

SECTIONS
{
  .psram (NOLOAD) : ALIGN(16)
  {
    *(.psram .psram.*);
  } > PSRAM
} INSERT AFTER .got;

ASSERT(ORIGIN(RAM) + LENGTH(RAM) - _stack_end >= STACK_RESERVE, "less than STACK_RESERVE left for the stack in RAM")
