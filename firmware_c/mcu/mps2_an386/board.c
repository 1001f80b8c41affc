/**
 * @file board.c
 * @brief fw_board.h on the MPS2 AN386 (Cortex-M4) as QEMU emulates it: CAN as slcan on
 * UART0, the clocks, the control task's interrupts, the NVM page, the start-up arguments.
 *
 * Start-up arguments (semihosting SYS_GET_CMDLINE, `-semihosting-config ...,arg=...`):
 *   trigger=frame  lock-step (the control task on each position frame); default: the timer
 *   nvm=PATH       the NVM image, read at boot and written by an XCP store
 *   boot=PATH      an image read at boot only (a store fails: nothing to write it to)
 * With neither, the firmware boots on the table's defaults with the NVM fault flag.
 *
 * Interrupt priorities (lower is more urgent): UART0 0x40 (the slcan line, XCP answered
 * in it), SysTick 0x80 (the timer's control task), PendSV 0xC0 (the lock-step control task).
 * The critical section (FW_CRITICAL_ENTER, this board's fw_board_critical_*) masks them all.
 *
 * Transmit: frames are queued as slcan lines in a ring; fw_board_can_flush writes the first
 * byte and the UART's transmit interrupt the rest, one byte each time the data register
 * empties. Receive: one interrupt per byte (the UART holds one), fed to the slcan parser.
 */
#include <stdbool.h>
#include <stdint.h>

#include "board.h"
#include "fw_board.h"
#include "fw_slcan.h"
#include "semihost.h"

#define REG(addr) (*(volatile uint32_t *)(addr))

#define UART0_BASE (0x40004000u)
#define UART_DATA REG(UART0_BASE + 0x00u)
#define UART_STATE REG(UART0_BASE + 0x04u)
#define UART_CTRL REG(UART0_BASE + 0x08u)
#define UART_INTSTATUS REG(UART0_BASE + 0x0Cu)
#define UART_BAUDDIV REG(UART0_BASE + 0x10u)
#define UART_STATE_TXFULL (1u << 0)
#define UART_STATE_RXFULL (1u << 1)
#define UART_CTRL_TX_EN (1u << 0)
#define UART_CTRL_RX_EN (1u << 1)
#define UART_CTRL_TX_INTEN (1u << 2)
#define UART_CTRL_RX_INTEN (1u << 3)
#define UART_INT_TX (1u << 0)
#define UART_INT_RX (1u << 1)
#define UART0_RX_IRQ (0u)
#define UART0_TX_IRQ (1u)

#define TIMER0_BASE (0x40000000u)
#define TIMER0_CTRL REG(TIMER0_BASE + 0x00u)
#define TIMER0_VALUE REG(TIMER0_BASE + 0x04u)
#define TIMER0_RELOAD REG(TIMER0_BASE + 0x08u)
#define TIMER1_BASE (0x40001000u)
#define TIMER1_CTRL REG(TIMER1_BASE + 0x00u)
#define TIMER1_VALUE REG(TIMER1_BASE + 0x04u)
#define TIMER1_RELOAD REG(TIMER1_BASE + 0x08u)

#define SYST_CSR REG(0xE000E010u)
#define SYST_RVR REG(0xE000E014u)
#define SYST_CVR REG(0xE000E018u)
#define SYST_CSR_RUN (0x7u) /* ENABLE | TICKINT | CLKSOURCE (the 25 MHz processor clock) */
#define NVIC_ISER0 REG(0xE000E100u)
#define NVIC_ISPR0 REG(0xE000E200u)
#define NVIC_IPR_BYTE(irq) (*(volatile uint8_t *)(0xE000E400u + (irq)))
#define SCB_ICSR REG(0xE000ED04u)
#define SCB_ICSR_PENDSVSET (1u << 28)
#define SCB_SHPR3 REG(0xE000ED20u)

#define COUNTS_PER_US (25u) /* SYSCLK, 25 MHz: the timers' and the processor's clock */
#define PERIOD_COUNTS (250000u) /* 10 ms */
#define TX_RING_BYTES (1024u)   /* a power of two */
#define ARGS_MAX (320u)

fw_slcan_t fw_board_slcan; /* not static: the bench reads its counters */
static uint8_t tx_ring[TX_RING_BYTES];
static uint32_t tx_head; /* written under the critical section */
static uint32_t tx_tail; /* written by the transmit interrupt and flush, masked */
static uint32_t critical_depth;
static uint32_t critical_primask;
static uint32_t clock_last;
static uint64_t clock_counts;
static volatile bool realigned;
static bool frame_trigger;
static char args[ARGS_MAX];
static const char *nvm_path;
static bool nvm_writable;

/** Frames the transmit ring had no room for; the bench reads it after a run. */
volatile uint32_t fw_board_tx_overflows;

static uint32_t irq_save(void)
{
    uint32_t primask;
    __asm__ volatile("mrs %0, primask\n\tcpsid i" : "=r"(primask)::"memory");
    return primask;
}

static void irq_restore(uint32_t primask)
{
    __asm__ volatile("msr primask, %0" ::"r"(primask) : "memory");
}

void fw_board_critical_enter(void)
{
    const uint32_t primask = irq_save();
    if (critical_depth == 0u) {
        critical_primask = primask;
    }
    critical_depth++;
}

void fw_board_critical_exit(void)
{
    critical_depth--;
    if (critical_depth == 0u) {
        irq_restore(critical_primask);
    }
}

/** The next word of the arguments after `key` ("key=value"), NUL-terminated in place. */
static const char *arg_value(char *text, const char *key)
{
    char *p = text;
    while (*p != '\0') {
        char *word = p;
        const char *k = key;
        while (*p != '\0' && *p != ' ') {
            p++;
        }
        if (*p == ' ') {
            *p++ = '\0';
        }
        while (*k != '\0' && *word == *k) {
            word++;
            k++;
        }
        if (*k == '\0' && *word == '=') {
            return word + 1;
        }
    }
    return 0;
}

static void read_args(void)
{
    static char copy[ARGS_MAX];
    const char *value;
    uint32_t i;
    if (!semihost_cmdline(args, ARGS_MAX)) {
        return;
    }
    for (i = 0u; i < ARGS_MAX; i++) {
        copy[i] = args[i];
    }
    value = arg_value(copy, "trigger");
    frame_trigger = value != 0 && value[0] == 'f';
    for (i = 0u; i < ARGS_MAX; i++) {
        copy[i] = args[i];
    }
    nvm_path = arg_value(args, "nvm");
    nvm_writable = nvm_path != 0;
    if (nvm_path == 0) {
        nvm_path = arg_value(copy, "boot");
    }
}

void board_init(void)
{
    fw_slcan_init(&fw_board_slcan);
    read_args();
    TIMER0_CTRL = 0u;
    TIMER0_RELOAD = 0xFFFFFFFFu;
    TIMER0_VALUE = 0xFFFFFFFFu;
    TIMER0_CTRL = 1u; /* enabled, no interrupt: free-running at 25 MHz */
    TIMER1_RELOAD = 0xFFFFFFFFu;
    TIMER1_VALUE = 0xFFFFFFFFu;
    TIMER1_CTRL = 1u; /* the tick probe's cycle counter, restarted as each control task starts */
    UART_BAUDDIV = 16u; /* the smallest divider the UART takes (its baud rate is not emulated) */
    UART_CTRL = UART_CTRL_TX_EN | UART_CTRL_TX_INTEN; /* receive: from fw_board_can_start */
    NVIC_IPR_BYTE(UART0_RX_IRQ) = 0x40u;
    NVIC_IPR_BYTE(UART0_TX_IRQ) = 0x40u;
    SCB_SHPR3 = (0x80u << 24) | (0xC0u << 16); /* SysTick, PendSV */
    NVIC_ISER0 = (1u << UART0_TX_IRQ);
}

void fw_board_can_start(void)
{
    /* the receiver and its interrupt together: a byte taken with the interrupt off would
     * sit in the 1-byte buffer with no interrupt ever raised for it, and the line stall */
    UART_CTRL = UART_CTRL_TX_EN | UART_CTRL_RX_EN | UART_CTRL_TX_INTEN | UART_CTRL_RX_INTEN;
    NVIC_ISER0 = (1u << UART0_RX_IRQ) | (1u << UART0_TX_IRQ);
    NVIC_ISPR0 = (1u << UART0_RX_IRQ); /* and look once, for a byte already there */
}

/** Queue bytes for the line, all or none; call with the critical section held. */
static bool tx_put(const uint8_t *bytes, uint32_t n)
{
    uint32_t i;
    if (TX_RING_BYTES - (tx_head - tx_tail) < n) {
        fw_board_tx_overflows = fw_board_tx_overflows + 1u;
        return false;
    }
    for (i = 0u; i < n; i++) {
        tx_ring[(tx_head + i) & (TX_RING_BYTES - 1u)] = bytes[i];
    }
    tx_head += n;
    return true;
}

/** The next queued byte into the UART if it can take one; interrupts masked. */
static void tx_next(void)
{
    if (tx_tail != tx_head && (UART_STATE & UART_STATE_TXFULL) == 0u) {
        UART_DATA = tx_ring[tx_tail & (TX_RING_BYTES - 1u)];
        tx_tail++;
    }
}

bool fw_board_can_send(const fw_can_frame_t *frame)
{
    uint8_t line[FW_SLCAN_FRAME_MAX];
    uint8_t n;
    bool queued = true;
    fw_board_critical_enter();
    n = fw_slcan_encode(&fw_board_slcan, frame, line); /* 0: the channel is closed, dropped */
    if (n > 0u) {
        queued = tx_put(line, n);
    }
    fw_board_critical_exit();
    return queued;
}

void fw_board_can_flush(void)
{
    fw_board_critical_enter();
    tx_next();
    fw_board_critical_exit();
}

void Uart0Tx_Handler(void)
{
    UART_INTSTATUS = UART_INT_TX;
    tx_next();
}

void Uart0Rx_Handler(void)
{
    UART_INTSTATUS = UART_INT_RX;
    while ((UART_STATE & UART_STATE_RXFULL) != 0u) {
        const uint8_t byte = (uint8_t)UART_DATA;
        fw_can_frame_t frame;
        uint8_t reply[FW_SLCAN_REPLY_MAX];
        uint8_t reply_len;
        const bool taken = fw_slcan_feed(&fw_board_slcan, byte, &frame, reply, &reply_len);
        if (reply_len > 0u) {
            fw_board_critical_enter();
            (void)tx_put(reply, reply_len);
            fw_board_critical_exit();
        }
        if (taken) {
            fw_board_can_rx_isr(&frame);
        }
        fw_board_can_flush();
    }
}

/* The tick probe's counter: timer 1 at 25 MHz (40 ns a count), restarted at the entry of
 * each control task (PendSV, SysTick), so that under QEMU's instruction counting its counts
 * keep the same phase against the instructions every tick: the same code, the same counts. */
uint32_t fw_board_cycles(void)
{
    return 0xFFFFFFFFu - TIMER1_VALUE;
}

static void cycles_restart(void)
{
    TIMER1_VALUE = 0xFFFFFFFFu;
}

uint32_t fw_board_time_us(void)
{
    uint32_t now;
    uint32_t us;
    fw_board_critical_enter(); /* called at least every 10 ms in real time: no lost wrap */
    now = 0xFFFFFFFFu - TIMER0_VALUE;
    clock_counts += (uint32_t)(now - clock_last);
    clock_last = now;
    us = (uint32_t)(clock_counts / COUNTS_PER_US);
    fw_board_critical_exit();
    return us;
}

uint32_t fw_board_nvm_read(uint8_t *dst, uint32_t capacity)
{
    return (nvm_path != 0) ? semihost_read_file(nvm_path, dst, capacity) : 0u;
}

bool fw_board_nvm_write(const uint8_t *src, uint32_t length)
{
    return nvm_writable && semihost_write_file(nvm_path, src, length);
}

bool fw_board_frame_trigger(void)
{
    return frame_trigger;
}

void fw_board_pend_tick(void)
{
    SCB_ICSR = SCB_ICSR_PENDSVSET;
}

void PendSV_Handler(void)
{
    cycles_restart();
    fw_board_tick_isr();
}

void fw_board_timer_start(void)
{
    SYST_RVR = PERIOD_COUNTS - 1u;
    SYST_CVR = 0u;
    SYST_CSR = SYST_CSR_RUN;
}

void fw_board_timer_align(uint32_t in_us)
{
    fw_board_critical_enter();
    SYST_RVR = in_us * COUNTS_PER_US - 1u;
    SYST_CVR = 0u; /* the counter reloads from RVR: the next interrupt in_us from now */
    realigned = true;
    fw_board_critical_exit();
}

void SysTick_Handler(void)
{
    cycles_restart();
    if (realigned) { /* the short period ran out: 10 ms from this interrupt on */
        SYST_RVR = PERIOD_COUNTS - 1u;
        SYST_CVR = 0u;
        realigned = false;
    }
    fw_board_timer_isr();
}

void fw_board_wait_for_interrupt(void)
{
    __asm__ volatile("wfi");
}
