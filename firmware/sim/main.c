// mecbot-sim: command line, MCU set-up, EEPROM persistence, the main loop
// (run cycles in chunks, pace them to the wall clock, serve the pty and the
// control socket) and a clean exit.
#define _GNU_SOURCE
#include <errno.h>
#include <getopt.h>
#include <libgen.h>
#include <limits.h>
#include <poll.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include <simavr/avr_eeprom.h>
#include <simavr/sim_elf.h>

#include "sim.h"


static volatile sig_atomic_t got_signal;

static void on_signal(int sig)
{
	(void)sig;
	got_signal = 1;
}

static void usage(FILE *f)
{
	fprintf(f,
		"usage: mecbot-sim [--link PATH] [--truth FILE] [--eeprom FILE] [--speed X]\n"
		"                  [--control SOCKET] [--no-reset-on-open] [--stats-json FILE]\n"
		"                  [--bootloader SECONDS] [--no-bootloader] [--seed N]\n"
		"                  [--robot FILE] [--set KEY=VALUE]... [--faults FILE] [--input FILE]\n"
		"                  [--output FILE] [--until SECONDS] [ELF]\n"
		"  --link PATH         symlink to the serial pty (default /tmp/mecbot-tty)\n"
		"  --truth FILE        write ground truth as JSON lines (100 Hz sim time)\n"
		"  --eeprom FILE       EEPROM image, loaded at start, saved on change and exit\n"
		"  --speed X           sim/wall time ratio (default 1 = real time, 0 = flat out)\n"
		"  --control SOCKET    Unix socket for fault injection and queries\n"
		"  --no-reset-on-open  do not reset the MCU when a host opens the port\n"
		"  --stats-json FILE   write the measurements as JSON at exit\n"
		"  --bootloader S      seconds in the bootloader after an external reset (default 0)\n"
		"  --no-bootloader     bare chip: no optiboot (MCUSR kept, WDT left on after its reset)\n"
		"  --seed N            seed of the random faults (bytes, encoders; default: time and pid)\n"
		"  --robot FILE        robot description (default: robot.toml of the source tree)\n"
		"  --set KEY=VALUE     change one value of the description (e.g. floor.mu=0.3)\n"
		"  --faults FILE       lines 'SECONDS COMMAND': control commands at simulated times\n"
		"  --input FILE        lines 'SECONDS TEXT': lines the host sends at simulated times\n"
		"  --output FILE       what the host receives, one line each: 'SECONDS TEXT' (sim time)\n"
		"  --until SECONDS     exit at this simulated time\n"
		"  ELF                 firmware (default: mecbot.elf beside this binary)\n");
}

/* ---- MCU ----------------------------------------------------------------- */
static void no_sleep(avr_t *avr, avr_cycle_count_t how_long)
{
	// simavr's raw sleep calls usleep(); our main loop does the pacing
	(void)avr;
	(void)how_long;
}

// After any reset of the MCU (ours or simavr's watchdog): cycle timers, pin
// registers and UART flags were cleared, so put the simulator's hooks back.
// The EEPROM and, unless the power was cut, the PCA9685 keep their contents.
static void script_attach(sim_t *s);

static void after_reset(sim_t *s, int cause)
{
	mcu_t *m = &s->mcu;
	m->reset_seen = 0;
	m->reset_request = RESET_NONE;
	s->avr->sleep = no_sleep;
	if (cause == RESET_POWER) {
		pca9685_power_on(&s->pca); // the shield's logic loses power too
		i2c_bus_set_hang(s, BUS_FREE);
	}
	plant_attach(s);
	link_attach(s);
	stats_reset_mcu(s);
	i2c_bus_after_reset(s);
	eeprom_after_reset(s);
	script_attach(s);
	if (cause == RESET_BROWNOUT && m->in_brownout) {
		// the detector holds the chip in reset; it boots when the rail is back
		fprintf(stderr, "mecbot-sim: MCU held in reset by the brown-out detector at t=%.3f s "
		        "(logic rail %.2f V)\n", sim_seconds(s), s->body.power.logic_v);
		return;
	}
	m->resets[cause]++;
	m->last_reset = cause;
	m->last_reset_at = sim_seconds(s);
	mcu_boot(m, s->avr, cause, sim_cycle(s));
	fprintf(stderr, "mecbot-sim: MCU %s reset at t=%.3f s%s\n", reset_cause_names[cause],
	        m->last_reset_at, m->boot_until ? " (bootloader)" : "");
}

static void do_reset(sim_t *s, int cause)
{
	mcu_reset(&s->mcu, s->avr, cause);
	after_reset(s, cause);
}

// The link and the control socket only ask for a reset; it happens here,
// between chunks of simulated time.
static void serve_reset_request(sim_t *s)
{
	if (s->mcu.reset_request != RESET_NONE)
		do_reset(s, s->mcu.reset_request);
}

static uint32_t static_ram_bytes(elf_firmware_t *f)
{
#if ELF_SYMBOLS
	for (uint32_t i = 0; i < f->symbolcount; i++) {
		const char *name = f->symbol[i]->symbol;
		if (strcmp(name, "__bss_end") == 0 || strcmp(name, "_end") == 0) {
			uint32_t a = f->symbol[i]->addr & 0xFFFF;
			if (a >= 0x100)
				return a - 0x100;
		}
	}
#endif
	return f->datasize + f->bsssize;
}

static char *default_elf(const char *argv0)
{
	static char path[PATH_MAX];
	char self[PATH_MAX];
	ssize_t n = readlink("/proc/self/exe", self, sizeof self - 1);
	if (n <= 0) {
		snprintf(self, sizeof self, "%s", argv0);
	} else {
		self[n] = 0;
	}
	snprintf(path, sizeof path, "%s/mecbot.elf", dirname(self));
	return path;
}

/* ---- main loop ------------------------------------------------------------ */
// Time in reset (brown-out) or in the bootloader: no firmware instruction
// runs, but the cycle timers (physics, encoders, scripts) do.
static void run_held(sim_t *s, avr_cycle_count_t end)
{
	avr_t *avr = s->avr;
	avr_cycle_count_t until = s->mcu.boot_until;
	if (!s->mcu.in_brownout && until < end)
		end = until;
	while (avr->cycle < end && s->mcu.reset_request == RESET_NONE && !s->quit) {
		avr_cycle_count_t next = avr_cycle_timer_process(avr);
		avr->cycle += next < end - avr->cycle ? next : end - avr->cycle;
	}
	if (s->mcu.in_brownout || s->mcu.reset_request != RESET_NONE)
		return;
	if (!mcu_in_bootloader(&s->mcu, sim_cycle(s))) {
		mcu_app_start(&s->mcu, avr);
		fprintf(stderr, "mecbot-sim: bootloader left, firmware starts at t=%.3f s\n",
		        sim_seconds(s));
	}
}

static void run_chunk(sim_t *s, avr_cycle_count_t cycles)
{
	avr_t *avr = s->avr;
	avr_cycle_count_t end = avr->cycle + cycles;
	stats_t *st = &s->stats;
	while (avr->cycle < end && !s->quit) {
		if (s->mcu.reset_request != RESET_NONE) {
			// asked for from inside a timer (brown-out, a scripted fault): serve it at once
			do_reset(s, s->mcu.reset_request);
			continue;
		}
		if (s->mcu.boot_until || s->mcu.in_brownout) {
			run_held(s, end);
			continue;
		}
		uint8_t ptr = avr->interrupts.running_ptr;
		int vector = ptr ? avr->interrupts.running[ptr - 1]->vector : 0;
		avr_cycle_count_t c0 = avr->cycle;
		int state = avr_run(avr);
		uint16_t sp = avr->data[R_SPL] | (avr->data[R_SPH] << 8);
		if (sp < st->min_sp && sp >= 0x100)
			st->min_sp = sp;
		stats_step(s, vector, avr->cycle - c0, state == cpu_Sleeping);
		if (avr->interrupts.running_ptr > ptr) {
			int v = avr->interrupts.running[avr->interrupts.running_ptr - 1]->vector;
			if (v < SIM_MAX_VECTORS)
				st->isr_calls[v]++;
		}
		if (s->mcu.reset_seen) {
			// simavr reset the chip by itself: its watchdog fired
			after_reset(s, mcu_reset_cause_after(avr, RESET_NONE));
		} else if (state == cpu_Done || state == cpu_Crashed) {
			fprintf(stderr, "mecbot-sim: firmware %s at pc=0x%04x t=%.3f s; resetting\n",
			        state == cpu_Done ? "stopped (sleep with interrupts off)" : "crashed",
			        avr->pc, sim_seconds(s));
			do_reset(s, RESET_CRASH);
		}
	}
}

static void service_io(sim_t *s, double timeout_s)
{
	struct pollfd fds[16];
	int n = 0;
	link_poll_fds(s, fds, &n);
	control_poll_fds(s, fds, &n);
	poll(fds, n, 0);
	link_service(s, fds, n);
	control_service(s, fds, n);
	serve_reset_request(s);
	if (timeout_s <= 0)
		return;
	// sleep until due or until a host/control byte arrives; a master with
	// no host reports POLLHUP at once, so leave it out while nobody listens
	n = 0;
	if (s->host_open)
		link_poll_fds(s, fds, &n);
	control_poll_fds(s, fds, &n);
	struct timespec ts = { (time_t)timeout_s, (long)((timeout_s - (time_t)timeout_s) * 1e9) };
	if (ppoll(fds, n, &ts, NULL) > 0) {
		link_service(s, fds, n);
		control_service(s, fds, n);
		serve_reset_request(s);
	}
}

/* ---- power: brown-outs of the logic rail and of the PCA9685 ------------------------ */
// After each physics step (from its cycle timer): the detector's state and the
// PCA9685's supply; a reset is only asked for (served by run_chunk at once).
void sim_power_check(sim_t *s)
{
	avr_cycle_count_t now = sim_cycle(s);
	const power_params_t *pp = &s->params.power;
	double logic = s->body.power.logic_v;
	int pca_low = logic < pp->pca_min_v || s->pca_low_until > now;
	if (pca_low != s->pca.unpowered) {
		s->pca.unpowered = pca_low;
		if (pca_low)
			s->pca.power_losses++;
		pca9685_power_on(&s->pca); // it comes back in its power-on state
		fprintf(stderr, "mecbot-sim: PCA9685 %s at t=%.3f s\n",
		        pca_low ? "lost its supply" : "powered again (power-on state)", sim_seconds(s));
	}
	mcu_t *m = &s->mcu;
	if (!m->in_brownout) {
		if (logic < pp->bod_v - pp->bod_hysteresis_v / 2) {
			m->in_brownout = 1;
			m->brownout_release = 0;
			m->reset_request = RESET_BROWNOUT;
		}
	} else if (logic > pp->bod_v + pp->bod_hysteresis_v / 2) {
		if (!m->brownout_release)
			m->brownout_release = now + (avr_cycle_count_t)(pp->reset_timeout_s * s->freq);
		else if (now >= m->brownout_release && m->reset_request == RESET_NONE) {
			m->in_brownout = 0;
			m->reset_request = RESET_BROWNOUT; // the reset ends: boot with BORF
		}
	} else {
		m->brownout_release = 0;
	}
}

/* ---- scripted runs ------------------------------------------------------------------ */
static avr_cycle_count_t script_timer(struct avr_t *avr, avr_cycle_count_t when, void *param)
{
	sim_t *s = param;
	(void)when;
	script_run_due(s);
	avr_cycle_count_t next = script_next_cycle(s);
	return next ? (next > avr->cycle ? next : avr->cycle + 1) : 0;
}

static avr_cycle_count_t until_timer(struct avr_t *avr, avr_cycle_count_t when, void *param)
{
	sim_t *s = param;
	(void)avr;
	(void)when;
	if (!s->quit)
		s->quit = 1;
	return 0;
}

// After init and after every reset (the reset cleared the cycle timers).
static void script_attach(sim_t *s)
{
	avr_t *avr = s->avr;
	avr_cycle_count_t now = sim_cycle(s), next = script_next_cycle(s);
	avr_cycle_timer_cancel(avr, script_timer, s);
	if (next)
		avr_cycle_timer_register(avr, next > now ? next - now : 1, script_timer, s);
	avr_cycle_timer_cancel(avr, until_timer, s);
	if (s->until_s > 0) {
		avr_cycle_count_t at = s->sim_start + (avr_cycle_count_t)(s->until_s * s->freq + 0.5);
		avr_cycle_timer_register(avr, at > now ? at - now : 1, until_timer, s);
	}
}

static void main_loop(sim_t *s)
{
	double pace_wall = wall_now();
	avr_cycle_count_t pace_cycle = sim_cycle(s);
	double last_warn = 0, last_eeprom = pace_wall;
	// 1 ms of sim time per chunk keeps I/O latency and pacing error small
	avr_cycle_count_t chunk = s->freq / 1000;
	if (s->speed == 0 || s->speed > 10)
		chunk = s->freq / 200;

	while (!s->quit) {
		if (got_signal)
			break;
		run_chunk(s, chunk);
		stats_window(s);
		double now = wall_now();
		double ahead = 0;
		if (s->speed > 0) {
			double sim_el = (double)(sim_cycle(s) - pace_cycle) / s->freq / s->speed;
			ahead = sim_el - (now - pace_wall);
			if (-ahead > s->pace_behind_s)
				s->pace_behind_s = -ahead; // the truth line says it (a stall caught up)
			if (ahead < -0.25) {
				// too far behind: say so (at most every 5 s) and re-anchor
				if (now - last_warn > 5.0) {
					fprintf(stderr, "mecbot-sim: cannot keep up with --speed %g "
					        "(%.0f ms behind)\n", s->speed, -ahead * 1e3);
					last_warn = now;
				}
				pace_wall = now;
				pace_cycle = sim_cycle(s);
				ahead = 0;
			}
		}
		service_io(s, ahead > 0.0002 ? ahead : 0);
		if (now - last_eeprom > 0.2) {
			eeprom_sync(s, 0);
			last_eeprom = now;
		}
	}
}

int main(int argc, char **argv)
{
	static sim_t sim;
	sim_t *s = &sim;
	static const struct option opts[] = {
		{ "link", required_argument, 0, 'l' },
		{ "truth", required_argument, 0, 't' },
		{ "eeprom", required_argument, 0, 'e' },
		{ "speed", required_argument, 0, 's' },
		{ "control", required_argument, 0, 'c' },
		{ "no-reset-on-open", no_argument, 0, 'n' },
		{ "stats-json", required_argument, 0, 'j' },
		{ "bootloader", required_argument, 0, 'b' },
		{ "no-bootloader", no_argument, 0, 'B' },
		{ "seed", required_argument, 0, 'S' },
		{ "robot", required_argument, 0, 'r' },
		{ "set", required_argument, 0, 'V' },
		{ "faults", required_argument, 0, 'f' },
		{ "input", required_argument, 0, 'i' },
		{ "output", required_argument, 0, 'o' },
		{ "until", required_argument, 0, 'u' },
		{ "help", no_argument, 0, 'h' },
		{ 0, 0, 0, 0 },
	};
	memset(s, 0, sizeof *s);
	s->link_path = "/tmp/mecbot-tty";
	s->speed = 1.0;
	s->reset_on_open = 1;
	s->mcu.optiboot = 1;
	s->master_fd = -1;
	s->control_fd = -1;
	int c;
	while ((c = getopt_long(argc, argv, "h", opts, NULL)) != -1) {
		switch (c) {
		case 'l': s->link_path = optarg; break;
		case 't': s->truth_path = optarg; break;
		case 'e': s->eeprom_path = optarg; break;
		case 's': {
			char *end;
			s->speed = strtod(optarg, &end);
			if (*end || s->speed < 0) {
				fprintf(stderr, "mecbot-sim: bad --speed %s\n", optarg);
				return 2;
			}
			break;
		}
		case 'c': s->control_path = optarg; break;
		case 'n': s->reset_on_open = 0; break;
		case 'j': s->stats_json_path = optarg; break;
		case 'b': {
			char *end;
			s->mcu.bootloader_s = strtod(optarg, &end);
			if (*end || s->mcu.bootloader_s < 0 || s->mcu.bootloader_s > 60) {
				fprintf(stderr, "mecbot-sim: bad --bootloader %s (0..60 s)\n", optarg);
				return 2;
			}
			break;
		}
		case 'B': s->mcu.optiboot = 0; break;
		case 'S': {
			char *end;
			s->seed = (unsigned)strtoul(optarg, &end, 10);
			if (*end || !*optarg) {
				fprintf(stderr, "mecbot-sim: bad --seed %s\n", optarg);
				return 2;
			}
			s->have_seed = 1;
			break;
		}
		case 'r': s->robot_path = optarg; break;
		case 'V':
			if (s->nsets >= SIM_MAX_SETS) {
				fprintf(stderr, "mecbot-sim: more than %d --set\n", SIM_MAX_SETS);
				return 2;
			}
			s->sets[s->nsets++] = optarg;
			break;
		case 'f': s->faults_path = optarg; break;
		case 'i': s->input_path = optarg; break;
		case 'o': s->output_path = optarg; break;
		case 'u': {
			char *end;
			s->until_s = strtod(optarg, &end);
			if (*end || !(s->until_s > 0)) {
				fprintf(stderr, "mecbot-sim: bad --until %s\n", optarg);
				return 2;
			}
			break;
		}
		case 'h': usage(stdout); return 0;
		default: usage(stderr); return 2;
		}
	}
	if (optind < argc - 1) {
		usage(stderr);
		return 2;
	}
	s->elf_path = optind < argc ? argv[optind] : default_elf(argv[0]);
	if (!s->robot_path)
		s->robot_path = ROBOT_DESCRIPTION_DEFAULT;
	if (params_load(&s->params, &s->desc, s->robot_path, s->sets, s->nsets) < 0 ||
	    board_from_description(&s->board, &s->desc) < 0) {
		fprintf(stderr, "mecbot-sim: %s\n", s->desc.error);
		return 2;
	}
	const char *unused = desc_unused(&s->desc);
	if (unused) {
		fprintf(stderr, "mecbot-sim: %s: %s is not a known key (typo?)\n", s->robot_path, unused);
		return 2;
	}

	static elf_firmware_t fw;
	if (elf_read_firmware(s->elf_path, &fw) != 0) {
		fprintf(stderr, "mecbot-sim: cannot read firmware %s\n", s->elf_path);
		return 1;
	}
	// The board decides the chip and its crystal; an ELF built for another one
	// runs on this board all the same (and its timing shows it).
	if (fw.mmcu[0] && strcmp(fw.mmcu, s->board.mcu) != 0)
		fprintf(stderr, "mecbot-sim: %s is built for %s, the board has a %s\n", s->elf_path,
		        fw.mmcu, s->board.mcu);
	if (fw.frequency && fw.frequency != (uint32_t)s->board.f_cpu)
		fprintf(stderr, "mecbot-sim: %s is built for %u Hz, the board runs at %.0f Hz\n",
		        s->elf_path, fw.frequency, s->board.f_cpu);
	snprintf(fw.mmcu, sizeof fw.mmcu, "%.31s", s->board.mcu);
	fw.frequency = (uint32_t)s->board.f_cpu;
	s->avr = avr_make_mcu_by_name(fw.mmcu);
	if (!s->avr) {
		fprintf(stderr, "mecbot-sim: unknown MCU %s\n", fw.mmcu);
		return 1;
	}
	avr_init(s->avr);
	s->avr->log = LOG_ERROR;
	avr_load_firmware(s->avr, &fw);
	s->avr->sleep = no_sleep;
	s->freq = s->avr->frequency;
	s->ramend = s->avr->ramend;
	s->eeprom_size = s->avr->e2end + 1 > 1024 ? 1024 : s->avr->e2end + 1;
	s->static_ram = static_ram_bytes(&fw);
	fprintf(stderr, "mecbot-sim: %s on %s @ %u Hz, static RAM %u bytes\n", s->elf_path,
	        fw.mmcu, s->freq, s->static_ram);

	// the random faults draw from their own generators; the physics has no randomness
	uint64_t seed = s->have_seed ? s->seed : ((uint64_t)time(NULL) << 20) ^ (uint64_t)getpid();
	s->rng_link = seed * 0x9E3779B97F4A7C15ull + 1;
	s->rng_enc = seed * 0xD1B54A32D192ED03ull + 2;
	s->sim_start = sim_cycle(s);
	if (script_load(s) < 0)
		return 2;
	pca9685_power_on(&s->pca);
	plant_init(s);
	eeprom_attach(s);
	eeprom_load(s);
	pca9685_attach(s);
	i2c_bus_attach(s);
	mcu_attach(&s->mcu, s->avr);
	stats_attach(s);
	plant_attach(s);
	link_attach(s);
	script_attach(s);
	s->mcu.last_reset = RESET_POWER;
	s->mcu.resets[RESET_POWER]++;
	mcu_boot(&s->mcu, s->avr, RESET_POWER, sim_cycle(s));

	if (s->output_path) {
		s->output = fopen(s->output_path, "w");
		if (!s->output) {
			fprintf(stderr, "mecbot-sim: cannot write %s: %s\n", s->output_path,
			        strerror(errno));
			return 1;
		}
	}
	if (s->truth_path) {
		s->truth = fopen(s->truth_path, "w");
		if (!s->truth) {
			fprintf(stderr, "mecbot-sim: cannot write %s: %s\n", s->truth_path,
			        strerror(errno));
			return 1;
		}
	}
	signal(SIGPIPE, SIG_IGN);
	struct sigaction sa;
	memset(&sa, 0, sizeof sa);
	sa.sa_handler = on_signal;
	sigaction(SIGINT, &sa, NULL);
	sigaction(SIGTERM, &sa, NULL);
	if (control_open(s) < 0 || link_open(s) < 0)
		return 1;
	s->wall_start = wall_now();

	main_loop(s);

	eeprom_sync(s, 0);
	link_flush_output(s);
	link_close(s);
	control_close(s);
	if (s->truth)
		fclose(s->truth);
	if (s->output)
		fclose(s->output);
	stats_print(s, stderr);
	if (s->stats_json_path) {
		static char buf[16384];
		stats_json(s, buf, sizeof buf);
		FILE *f = fopen(s->stats_json_path, "w");
		if (f) {
			fprintf(f, "%s\n", buf);
			fclose(f);
		}
	}
	return s->quit == 2 ? 2 : 0;
}
