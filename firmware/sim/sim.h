// mecbot-sim: the real firmware ELF in simavr, with a PCA9685, four DC motors,
// four Hall quadrature encoders, power and a mecanum body around it. Shared
// state of all the simulator's modules (single-threaded: everything runs in
// the main loop). The robot, its wiring included, comes from the robot
// description (robot.toml), never from the firmware's config.h.
#ifndef MECBOT_SIM_H
#define MECBOT_SIM_H

#include <stdint.h>
#include <poll.h>
#include <stdio.h>

#include <simavr/sim_avr.h>
#include <simavr/sim_io.h>
#include <simavr/sim_cycle_timers.h>

#include "model.h"

#define WHEEL_COUNT MODEL_WHEELS
#define SIM_MAX_VECTORS 32
#define SIM_MAX_SETS 64

/* ---- The board as built (board.c, from the description) ------------------ */
typedef struct board_t {
	uint8_t pca_address;           // 7-bit
	uint8_t channels[WHEEL_COUNT][3]; // per wheel: PWM, IN1, IN2 (its terminal's)
	char enc_port[WHEEL_COUNT];    // 'B', 'C', 'D'
	uint8_t enc_a[WHEEL_COUNT], enc_b[WHEEL_COUNT];
	char heartbeat_port;
	uint8_t heartbeat_bit;
	double control_period_s;       // what the heartbeat should toggle at
	double link_baud;              // what the host opens
	double bridge_baud;            // what the USB-serial chip clocks on the wire
	double encoder_phase_deg, encoder_duty_percent; // nominal Hall outputs
	int encoder_sign;              // +1: A leads B while the motor turns its positive way
	int unplugged_pullup;          // an unplugged line reads the MCU's pull-up (else it floats low)
	char mcu[32];
	double f_cpu;                  // the board's crystal
} board_t;

/* ---- PCA9685 ---------------------------------------------------------- */
typedef struct pca9685_t {
	uint8_t regs[256];
	uint8_t pointer;      // register pointer (auto-increments when MODE1.AI)
	int selected;         // addressed by the current transaction
	int byte_index;       // data bytes seen in the current write transaction
	int nack_all;         // fault injection: "i2c off"
	int unpowered;        // its VDD is below its minimum: no answer, outputs off
	int bus_held;         // SDA held low by a slave ("i2c hang"): sees nothing
	int warned_no_ai;     // warned once about multi-byte writes without AI
	uint32_t transactions;
	uint32_t nacked;
	uint32_t power_losses;
} pca9685_t;

/* ---- One Hall quadrature encoder (encoders.c) ------------------------------ */
enum drive_mode { DRIVE_COAST = 0, DRIVE_FORWARD, DRIVE_REVERSE, DRIVE_BRAKE };
enum enc_event_kind { ENC_EV_LINE, ENC_EV_GLITCH, ENC_EV_GLITCH_END, ENC_EV_BREAK,
	ENC_EV_BREAK_END };
#define ENC_QUEUE 24

typedef struct enc_event_t {
	avr_cycle_count_t cycle;
	int kind;             // enum enc_event_kind
	int line;             // 0 = A, 1 = B
	int level;
} enc_event_t;

typedef struct encoder_t {
	struct sim_t *sim;    // owner (simavr's timer callbacks get the encoder)
	int index;
	char port;            // pin map (the description's wiring)
	uint8_t bit_a, bit_b;
	avr_irq_t *irq_a, *irq_b;
	// the magnet and the two Hall switches
	double rate;          // counts/s the shaft turns at (shaft sign)
	double pos;           // continuous position in counts at pos_cycle (4 counts = 1 cycle)
	avr_cycle_count_t pos_cycle;
	double edge_at[4];    // edge positions within a cycle: A rise, A fall, B rise, B fall
	int hall[2];          // the switches' outputs (after jitter)
	int target[2];        // what they are switching to (before jitter)
	// faults
	double phase_error_deg, duty_error_percent, jitter_us, glitch_hz, intermittent_hz;
	int lines_swapped;    // "wiring encoder-reversed"
	int dead;             // "encoder-dead": outputs frozen
	int frozen[2];
	int channel_lost[2];  // "encoder-channel W A|B on": that line reads its pull-up
	int unplugged;        // "encoder-unplugged": both read their pull-ups
	int broken;           // intermittent connector open right now
	int glitch_on[2];     // a noise pulse inverts this line right now
	enc_event_t queue[ENC_QUEUE];
	int queued;
	// what reaches the pins, and an ideal decoder of it (the truth's "ticks")
	int pin_level[2];     // A pin, B pin
	int64_t count;        // decoded from the pins (shaft sign)
	uint64_t edges;       // pin changes
	uint64_t glitches, breaks, decode_errors;
} encoder_t;

/* ---- Wiring faults between the shield, the motors and the encoders (plant.c) ---- */
typedef struct wiring_t {
	int motor_reversed[WHEEL_COUNT]; // motor leads swapped at the shield
	int motor_source[WHEEL_COUNT];   // shield output driving each wheel's motor
} wiring_t;

/* ---- Measurements ------------------------------------------------------ */
typedef struct stats_t {
	avr_cycle_count_t start_cycle;     // cycle (absolute sim cycles) stats began
	uint64_t isr_cycles[SIM_MAX_VECTORS];
	uint64_t isr_calls[SIM_MAX_VECTORS];
	uint64_t sleep_cycles;
	// windowed encoder-ISR share (1 s of sim time)
	avr_cycle_count_t window_start;
	uint64_t window_enc_cycles;
	uint64_t window_edges;
	double enc_share_peak;             // highest 1 s window share
	double enc_share_peak_edges_per_s; // edges/s in that window
	// heartbeat / control period
	avr_cycle_count_t last_toggle;
	int have_toggle;
	uint32_t heartbeat_level; // last heartbeat level seen (0 after a reset)
	uint64_t periods;
	double period_mean, period_m2, period_min, period_max; // seconds (Welford)
	double period_max_at, period_min_at; // sim seconds of the extreme periods
	uint64_t periods_out_of_tol;       // outside the nominal period +- 0.5 ms
	// stack
	uint16_t min_sp;
	// UART
	uint64_t rx_bytes;   // host -> firmware (delivered to the UART)
	uint64_t tx_bytes;   // firmware -> host (written by the firmware)
	uint64_t rx_dropped, tx_dropped, rx_corrupted, tx_corrupted;
	uint64_t rx_framing_errors, tx_framing_errors; // baud mismatch
	uint64_t tx_discarded_no_host;
	uint64_t rx_lost_in_bootloader;
	double last_line_rx_at_s;   // sim time the UART took the last host '\n'
	// PCA9685 motor outputs: when all four last went to duty 0 (brake or coast)
	int motors_driving;
	double motors_stopped_at_s;
	// EEPROM
	uint64_t eeprom_writes, eeprom_busy_writes_ignored, eeprom_ready_irqs;
	double eeprom_busy_s;
} stats_t;

/* ---- The I2C bus and its "hang" fault (i2c_bus.c) ------------------------ */
enum bus_hang { BUS_FREE = 0, BUS_HELD, BUS_STUCK };

typedef struct i2c_bus_t {
	int hang;                     // enum bus_hang
	struct avr_twi_t *twi;        // simavr's TWI unit
	avr_io_write_t twcr_write;    // its TWCR handler, which we wrap
	void *twcr_param;
	avr_cycle_timer_t held_step;  // the TWI step the held bus keeps from completing
	int have_held_step;
	uint8_t portc, ddrc;          // to follow SCL (PC5) while the TWI is off
	int scl_level, scl_rises;
	uint32_t bus_clears;          // 9-pulse bus clears seen
} i2c_bus_t;

/* ---- The chip: resets, brown-out and the bootloader (mcu.c) ----------------- */
enum reset_cause { RESET_NONE = 0, RESET_POWER, RESET_EXTERNAL, RESET_WATCHDOG, RESET_CRASH,
	RESET_BROWNOUT, RESET_CAUSES };

typedef struct mcu_t {
	avr_io_t io;                  // first member: simavr calls io.reset on every reset
	int reset_seen;               // set by io.reset (simavr's own WDT reset included)
	int reset_request;            // enum reset_cause asked for by the link or the control socket
	int optiboot;                 // model the Uno's bootloader (default) or a bare chip
	avr_io_write_t wdtcsr_write;  // simavr's WDTCSR handler, which we wrap
	void *wdtcsr_param;
	double bootloader_s;          // time in the bootloader after an external reset
	avr_cycle_count_t boot_until; // absolute sim cycle the app starts (0: running)
	int in_brownout;              // the brown-out detector holds the chip in reset
	avr_cycle_count_t brownout_release; // rail good again: reset ends at this cycle (0: not yet)
	uint32_t resets[RESET_CAUSES];
	int last_reset;
	double last_reset_at;
} mcu_t;

/* ---- The serial wire at a baud mismatch (link.c) ---------------------------- */
#define WIRE_FRAMES 64
typedef struct wire_t {
	double tx_bit_cycles, rx_bit_cycles;  // bit times of the sender and the receiver
	double frame_start[WIRE_FRAMES];      // cycles, ring
	uint8_t frame_byte[WIRE_FRAMES];
	int head, count;
	double search_from;                   // the receiver looks for a start bit from here
} wire_t;

/* ---- Scripted runs in simulated time (script.c) ------------------------------ */
enum script_kind { SCRIPT_FAULT, SCRIPT_INPUT };
typedef struct script_event_t {
	avr_cycle_count_t cycle;      // relative to sim start
	int kind;
	int line;                     // in its file
	char text[256];
} script_event_t;

typedef struct script_t {
	script_event_t *events;
	int count, next;
} script_t;

/* ---- The whole simulator ------------------------------------------------ */
typedef struct sim_t {
	avr_t *avr;
	const char *elf_path;
	uint32_t freq;
	uint32_t static_ram;     // .data + .bss bytes
	uint16_t ramend;

	// options
	const char *link_path;
	const char *truth_path;
	const char *eeprom_path;
	const char *control_path;
	const char *stats_json_path;
	const char *robot_path;
	const char *faults_path;
	const char *input_path;
	const char *output_path;
	char *sets[SIM_MAX_SETS];
	int nsets;
	double until_s;          // > 0: exit at this sim time
	double speed;            // 1 = real time, 0 = flat out
	double pace_behind_s;    // most the run fell behind its real-time pace since the last truth line
	unsigned seed;           // --seed: the random faults (bytes, encoders)
	int have_seed;
	int reset_on_open;

	// the robot
	desc_t desc;
	board_t board;

	// link
	int master_fd;           // -1 while unplugged
	char pty_name[128];
	int host_open;           // a host has the slave end open
	double replug_at;        // wall time to re-create the pty (unplugged)
	double replug_at_s;      // ... or sim time (unplug from a --faults script)
	double tx_hold_until;    // wall time before which firmware output waits (see link.c)
	uint8_t host_rx[4096];   // host -> firmware, waiting for the UART
	int host_rx_len;
	uint8_t host_tx[65536];  // firmware -> host, waiting for the pty
	int host_tx_len;
	int uart_xoff;
	int feeding;             // the byte-clock timer is running
	double mcu_baud;         // from UBRR0 / U2X0 as the firmware set them
	int ubrr, u2x;
	wire_t wire_in, wire_out; // host -> MCU, MCU -> host, when the bauds differ
	double noise_rate, drop_rate;
	FILE *output;            // --output: what the host receives, with sim times
	char out_line[512];
	int out_len;

	// devices
	mcu_t mcu;
	i2c_bus_t bus;
	pca9685_t pca;
	encoder_t enc[WHEEL_COUNT];
	uint8_t ext_mask[3], ext_value[3];  // per port B, C, D: encoder pin levels
	wiring_t wiring;
	avr_cycle_count_t logic_low_until;  // "brownout logic": the rail is low until then
	avr_cycle_count_t pca_low_until;    // "brownout pca"

	// eeprom (eeprom.c)
	uint8_t eeprom[1024];
	uint8_t eeprom_saved[1024];
	int eeprom_size;
	struct avr_eeprom_t *ee;       // simavr's EEPROM unit, whose EECR we take over
	int ee_busy;                   // a write is under way (EEPE reads 1)
	avr_cycle_count_t ee_done_at;
	uint16_t ee_addr;
	uint8_t ee_data;
	int ee_mode;                   // EEPM bits: 0 erase+write, 1 erase, 2 write
	avr_cycle_count_t ee_mpe_until; // EEMPE set: EEPE accepted until this cycle

	// the robot's physics (model.h)
	robot_params_t params;
	robot_faults_t faults;
	robot_state_t body;
	motor_cmd_t cmd[WHEEL_COUNT];       // what each motor receives, after the wiring
	double shield_duty[WHEEL_COUNT];    // shield output per motor, PWM equivalent, shaft sign
	FILE *truth;
	avr_cycle_count_t next_truth_cycle;

	// random faults: one generator each, seeded from --seed
	uint64_t rng_link, rng_enc;

	// scripted runs
	script_t script;

	// control socket
	int control_fd;
	int client_fd[8];
	char client_buf[8][512];
	int client_len[8];

	stats_t stats;
	int quit;
	double wall_start;
	avr_cycle_count_t sim_start;
} sim_t;

/* clock.c */
double wall_now(void);
avr_cycle_count_t sim_cycle(sim_t *s);       // absolute, monotonic across resets
double sim_seconds(sim_t *s);
double rng_unit(uint64_t *state);            // uniform [0, 1), xorshift64*

/* board.c */
int board_from_description(board_t *b, desc_t *d);
int board_port_bit(desc_t *d, const char *pin, char *port, uint8_t *bit);

/* pca9685.c */
void pca9685_attach(sim_t *s);
void pca9685_power_on(pca9685_t *p);
// per motor: signed PWM-equivalent duty (shaft sign) and drive mode
void pca9685_motor_output(const sim_t *s, int wheel, double *duty, int *mode);

/* encoders.c */
void encoders_init(sim_t *s);
void encoders_attach(sim_t *s);              // after init and after every reset
void encoder_advance(encoder_t *e, avr_cycle_count_t now); // emit the edges passed by now
void encoder_set_rate(encoder_t *e, double rate);          // from now on (shaft counts/s)
void encoder_set_lines_swapped(encoder_t *e, int on);
void encoder_set_dead(encoder_t *e, int on);
void encoder_set_shape(encoder_t *e, double phase_error_deg, double duty_error_percent);
void encoder_set_jitter(encoder_t *e, double us);
void encoder_set_glitch(encoder_t *e, double hz);
void encoder_set_intermittent(encoder_t *e, double hz);
void encoder_set_channel_lost(encoder_t *e, int line, int on);
void encoder_set_unplugged(encoder_t *e, int on);

/* plant.c */
void plant_init(sim_t *s);
void plant_attach(sim_t *s);                 // after init and after every reset
int plant_set_swap(sim_t *s, int a, int b, int on);
int truth_json(sim_t *s, char *buf, int len);
int params_json(sim_t *s, char *buf, int len);

/* link.c */
int link_open(sim_t *s);
void link_close(sim_t *s);
void link_attach(sim_t *s);                  // after init and after every reset
void link_poll_fds(sim_t *s, struct pollfd *fds, int *n);
void link_service(sim_t *s, struct pollfd *fds, int n);
void link_unplug(sim_t *s, double seconds, int sim_time);
void link_host_write(sim_t *s, const uint8_t *data, int len); // bytes the host sends
void link_flush_output(sim_t *s);

/* control.c */
int control_open(sim_t *s);
void control_close(sim_t *s);
void control_poll_fds(sim_t *s, struct pollfd *fds, int *n);
void control_service(sim_t *s, struct pollfd *fds, int n);
// Execute one command line (modified in place); the reply without newline.
void control_command(sim_t *s, char *line, char *reply, int len, int scripted);

/* script.c */
int script_load(sim_t *s);
avr_cycle_count_t script_next_cycle(sim_t *s);    // absolute; 0 when none left
void script_run_due(sim_t *s);

/* stats.c */
void stats_attach(sim_t *s);
void stats_reset_mcu(sim_t *s);
void stats_step(sim_t *s, int vector_before, avr_cycle_count_t cycles, int sleeping);
void stats_edge(sim_t *s);
void stats_window(sim_t *s);
int stats_json(sim_t *s, char *buf, int len);
void stats_print(sim_t *s, FILE *f);

/* i2c_bus.c */
void i2c_bus_attach(sim_t *s);               // once, after avr_init
void i2c_bus_after_reset(sim_t *s);
void i2c_bus_set_hang(sim_t *s, int hang);   // enum bus_hang

/* mcu.c */
extern const char *const reset_cause_names[RESET_CAUSES];
void mcu_attach(mcu_t *m, avr_t *avr);       // once, after avr_init
void mcu_reset(mcu_t *m, avr_t *avr, int cause);
void mcu_boot(mcu_t *m, avr_t *avr, int cause, avr_cycle_count_t now);
int mcu_in_bootloader(const mcu_t *m, avr_cycle_count_t now);
int mcu_held(const mcu_t *m, avr_cycle_count_t now); // in reset or in the bootloader
void mcu_app_start(mcu_t *m, avr_t *avr);
int mcu_reset_cause_after(avr_t *avr, int requested);

/* eeprom.c */
void eeprom_attach(sim_t *s);                // once, after avr_init
void eeprom_after_reset(sim_t *s);
void eeprom_load(sim_t *s);
void eeprom_sync(sim_t *s, int force);

/* main.c */
void sim_power_check(sim_t *s);              // after each physics step: brown-outs

#endif
