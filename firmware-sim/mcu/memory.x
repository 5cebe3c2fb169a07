/* mps2-an500 (AN500, Cortex-M7) as QEMU models it (hw/arm/mps2.c): 4 MiB ZBT SSRAM1 at 0x0,
   where the image is loaded and runs from (the "flash"), and 4 MiB ZBT SSRAM2/3 at
   0x20000000 for data, bss and the stack. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
}
