/* mps2-an500 (QEMU): code at 0x00000000 (4 MiB), data at 0x20000000 (4 MiB). The vector table
 * first; .data is copied from flash at reset, .bss zeroed; the stack is its own region at the top
 * of what the program uses, painted at reset for the high-water mark. */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x00000000, LENGTH = 4M
    RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 4M
}

STACK_SIZE = 16K;
ENTRY(reset_handler)

SECTIONS
{
    .text :
    {
        KEEP(*(.vectors))
        *(.text*)
        *(.rodata*)
        . = ALIGN(4);
    } > FLASH

    .ARM.exidx :
    {
        *(.ARM.exidx* .gnu.linkonce.armexidx.*)
    } > FLASH

    __data_load = LOADADDR(.data);
    .data :
    {
        . = ALIGN(8);
        __data_start = .;
        *(.data*)
        . = ALIGN(8);
        __data_end = .;
    } > RAM AT > FLASH

    .bss (NOLOAD) :
    {
        . = ALIGN(8);
        __bss_start = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(8);
        __bss_end = .;
    } > RAM

    .stack (NOLOAD) :
    {
        . = ALIGN(8);
        __stack_bottom = .;
        . = . + STACK_SIZE;
        __stack_top = .;
    } > RAM

    /* newlib's nosys stubs name these; the firmware has no heap and never calls malloc. */
    end = __stack_top;
    _end = end;
}
