/* Minimal Cortex-M4 start-up for QEMU's mps2-an386: vector table, FPU on, newlib's _start. */
extern void _start(void);
extern char __stack_top;
void reset_handler(void);
static void fault(void) { for (;;) { } }
__attribute__((section(".vectors"), used)) static void (*const vectors[16])(void) = {
    (void (*)(void))&__stack_top, reset_handler, fault, fault, fault, fault, fault, 0, 0, 0, 0,
    fault, fault, 0, fault, fault};
void reset_handler(void)
{
    *(volatile unsigned long *)0xE000ED88u |= 0xFul << 20; /* CPACR: CP10, CP11 full access */
    __asm volatile("dsb\n isb");
    _start();
}
