/*
 * mps2_an386.ld: the firmware's memory on the MPS2 AN386 board (a Cortex-M4) as QEMU
 * emulates it (`qemu-system-arm -M mps2-an386`): code from 0x00000000 (ZBT SSRAM1,
 * where QEMU loads the image and the core reads its vector table), data from 0x20000000
 * (ZBT SSRAM2/3). The board has 4 MiB of each; the regions below are a typical Cortex-M4
 * part's 256 KiB flash and 64 KiB RAM, so that the link fails where such a part would
 * not hold the firmware, and the footprint reads against them.
 */
ENTRY(Reset_Handler)

MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 256K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 64K
}

STACK_SIZE = 4K;

SECTIONS
{
    .text :
    {
        KEEP(*(.vectors))
        *(.text .text.*)
        *(.rodata .rodata.*)
        . = ALIGN(4);
    } > FLASH

    .ARM.exidx :
    {
        *(.ARM.exidx .ARM.exidx.*)
    } > FLASH

    .data :
    {
        . = ALIGN(4);
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > FLASH
    _sidata = LOADADDR(.data);

    .bss (NOLOAD) :
    {
        . = ALIGN(4);
        _sbss = .;
        *(.bss .bss.*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM

    /* the one stack (MSP: main and every interrupt), painted at reset (startup.c) */
    .stack (NOLOAD) :
    {
        . = ALIGN(8);
        _stack_bottom = .;
        . = . + STACK_SIZE;
        _stack_top = .;
    } > RAM

    /DISCARD/ :
    {
        *(.ARM.attributes.discard)
    }
}
