#define _GNU_SOURCE
// Fault injection and inspection over a Unix stream socket: one text command
// per line, one reply line ("ok ..." or "error ...").
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include "sim.h"

#define MAX_CLIENTS 8

#define wheel_names model_wheel_names

int control_open(sim_t *s)
{
	struct sockaddr_un addr;
	for (int i = 0; i < MAX_CLIENTS; i++)
		s->client_fd[i] = -1;
	s->control_fd = -1;
	if (!s->control_path)
		return 0;
	if (strlen(s->control_path) >= sizeof addr.sun_path) {
		fprintf(stderr, "mecbot-sim: control socket path too long\n");
		return -1;
	}
	int fd = socket(AF_UNIX, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
	if (fd < 0) {
		perror("mecbot-sim: socket");
		return -1;
	}
	memset(&addr, 0, sizeof addr);
	addr.sun_family = AF_UNIX;
	strcpy(addr.sun_path, s->control_path);
	unlink(s->control_path);
	if (bind(fd, (struct sockaddr *)&addr, sizeof addr) < 0 || listen(fd, 4) < 0) {
		fprintf(stderr, "mecbot-sim: control socket %s: %s\n", s->control_path,
		        strerror(errno));
		close(fd);
		return -1;
	}
	s->control_fd = fd;
	return 0;
}

void control_close(sim_t *s)
{
	for (int i = 0; i < MAX_CLIENTS; i++)
		if (s->client_fd[i] >= 0)
			close(s->client_fd[i]);
	if (s->control_fd >= 0) {
		close(s->control_fd);
		unlink(s->control_path);
		s->control_fd = -1;
	}
}

void control_poll_fds(sim_t *s, struct pollfd *fds, int *n)
{
	if (s->control_fd < 0)
		return;
	fds[*n].fd = s->control_fd;
	fds[*n].events = POLLIN;
	fds[*n].revents = 0;
	(*n)++;
	for (int i = 0; i < MAX_CLIENTS; i++) {
		if (s->client_fd[i] < 0)
			continue;
		fds[*n].fd = s->client_fd[i];
		fds[*n].events = POLLIN;
		fds[*n].revents = 0;
		(*n)++;
	}
}

static int wheel_by_name(const char *name)
{
	for (int i = 0; i < WHEEL_COUNT; i++)
		if (strcmp(name, wheel_names[i]) == 0)
			return i;
	return -1;
}

static int parse_rate(const char *arg, double *out)
{
	char *end;
	if (!arg)
		return -1;
	double v = strtod(arg, &end);
	if (end == arg || *end || v < 0 || v > 1)
		return -1;
	*out = v;
	return 0;
}

// "on" -> 1, "off" -> 0, anything else -> -1
static int parse_on_off(const char *arg)
{
	if (arg && strcmp(arg, "on") == 0)
		return 1;
	if (arg && strcmp(arg, "off") == 0)
		return 0;
	return -1;
}

static int parse_number(const char *arg, double lo, double hi, double *out)
{
	char *end;
	if (!arg)
		return -1;
	double v = strtod(arg, &end);
	if (end == arg || *end || !(v >= lo && v <= hi))
		return -1;
	*out = v;
	return 0;
}

// "wiring motor-reversed|encoder-reversed W on|off", "wiring swap-motors W W on|off"
static void wiring_command(sim_t *s, int argc, char **argv, char *reply, int len)
{
	const char *what = argc > 1 ? argv[1] : "";
	if (strcmp(what, "swap-motors") == 0) {
		int a = argc == 5 ? wheel_by_name(argv[2]) : -1;
		int b = argc == 5 ? wheel_by_name(argv[3]) : -1;
		int on = argc == 5 ? parse_on_off(argv[4]) : -1;
		if (a < 0 || b < 0 || on < 0 || a == b) {
			snprintf(reply, len, "error usage: wiring swap-motors WHEEL WHEEL on|off "
			         "(two different wheels of FL FR RL RR)");
			return;
		}
		if (plant_set_swap(s, a, b, on) < 0) {
			snprintf(reply, len, "error %s and %s are %s", wheel_names[a], wheel_names[b],
			         on ? "already in a swap" : "not swapped with each other");
			return;
		}
		snprintf(reply, len, "ok wiring swap-motors %s %s %s", wheel_names[a], wheel_names[b],
		         on ? "on" : "off");
		return;
	}
	int motor = strcmp(what, "motor-reversed") == 0;
	int encoder = strcmp(what, "encoder-reversed") == 0;
	int w = argc == 4 ? wheel_by_name(argv[2]) : -1;
	int on = argc == 4 ? parse_on_off(argv[3]) : -1;
	if ((!motor && !encoder) || w < 0 || on < 0) {
		snprintf(reply, len, "error usage: wiring motor-reversed|encoder-reversed WHEEL on|off, "
		         "wiring swap-motors WHEEL WHEEL on|off");
		return;
	}
	if (motor)
		s->wiring.motor_reversed[w] = on;
	else
		encoder_set_lines_swapped(&s->enc[w], on);
	snprintf(reply, len, "ok wiring %s %s %s", what, wheel_names[w], on ? "on" : "off");
}

// "on" -> 1, "off" -> 0 for the encoder faults' last argument; usage on error.
static int wheel_and_on(sim_t *s, int argc, char **argv, int want, int *w, int *on, char *reply,
                        int len, const char *usage)
{
	(void)s;
	*w = argc == want ? wheel_by_name(argv[1]) : -1;
	*on = argc == want ? parse_on_off(argv[want - 1]) : -1;
	if (*w < 0 || *on < 0) {
		snprintf(reply, len, "error usage: %s", usage);
		return -1;
	}
	return 0;
}

static int wheel_and_number(int argc, char **argv, double lo, double hi, int *w, double *v,
                            char *reply, int len, const char *usage)
{
	*w = argc == 3 ? wheel_by_name(argv[1]) : -1;
	if (*w < 0 || parse_number(argv[2], lo, hi, v) < 0) {
		snprintf(reply, len, "error usage: %s", usage);
		return -1;
	}
	return 0;
}

// The Hall encoders' faults: encoder-phase/duty/jitter/glitch/intermittent
// WHEEL NUMBER, encoder-channel WHEEL A|B on|off, encoder-unplugged WHEEL on|off.
// Returns 0 when cmd is not one of them.
static int encoder_command(sim_t *s, const char *cmd, int argc, char **argv, char *reply, int len)
{
	int w, on;
	double v;
	encoder_t *e;
	if (strcmp(cmd, "encoder-phase") == 0) {
		if (wheel_and_number(argc, argv, -80, 80, &w, &v, reply, len,
		                     "encoder-phase FL|FR|RL|RR DEGREES (error, -80..80; 0 is ideal)") == 0) {
			e = &s->enc[w];
			encoder_set_shape(e, v, e->duty_error_percent);
			snprintf(reply, len, "ok encoder-phase %s %g", wheel_names[w], v);
		}
	} else if (strcmp(cmd, "encoder-duty") == 0) {
		if (wheel_and_number(argc, argv, -40, 40, &w, &v, reply, len,
		                     "encoder-duty FL|FR|RL|RR PERCENT (error, -40..40; 0 is ideal)") == 0) {
			e = &s->enc[w];
			encoder_set_shape(e, e->phase_error_deg, v);
			snprintf(reply, len, "ok encoder-duty %s %g", wheel_names[w], v);
		}
	} else if (strcmp(cmd, "encoder-jitter") == 0) {
		if (wheel_and_number(argc, argv, 0, 1000, &w, &v, reply, len,
		                     "encoder-jitter FL|FR|RL|RR US (0..1000; 0 is ideal)") == 0) {
			encoder_set_jitter(&s->enc[w], v);
			snprintf(reply, len, "ok encoder-jitter %s %g", wheel_names[w], v);
		}
	} else if (strcmp(cmd, "encoder-glitch") == 0) {
		if (wheel_and_number(argc, argv, 0, 100000, &w, &v, reply, len,
		                     "encoder-glitch FL|FR|RL|RR HZ (0..100000; 0 is off)") == 0) {
			encoder_set_glitch(&s->enc[w], v);
			snprintf(reply, len, "ok encoder-glitch %s %g", wheel_names[w], v);
		}
	} else if (strcmp(cmd, "encoder-intermittent") == 0) {
		if (wheel_and_number(argc, argv, 0, 1000, &w, &v, reply, len,
		                     "encoder-intermittent FL|FR|RL|RR HZ (0..1000; 0 is off)") == 0) {
			encoder_set_intermittent(&s->enc[w], v);
			snprintf(reply, len, "ok encoder-intermittent %s %g", wheel_names[w], v);
		}
	} else if (strcmp(cmd, "encoder-channel") == 0) {
		int line = argc == 4 ? (strcmp(argv[2], "A") == 0 ? 0 : strcmp(argv[2], "B") == 0 ? 1 : -1)
		                     : -1;
		w = argc == 4 ? wheel_by_name(argv[1]) : -1;
		on = argc == 4 ? parse_on_off(argv[3]) : -1;
		if (w < 0 || line < 0 || on < 0) {
			snprintf(reply, len, "error usage: encoder-channel FL|FR|RL|RR A|B on|off "
			         "(on: that line is lost and reads its pull-up)");
		} else {
			encoder_set_channel_lost(&s->enc[w], line, on);
			snprintf(reply, len, "ok encoder-channel %s %s %s", wheel_names[w], argv[2],
			         on ? "on" : "off");
		}
	} else if (strcmp(cmd, "encoder-unplugged") == 0) {
		if (wheel_and_on(s, argc, argv, 3, &w, &on, reply, len,
		                 "encoder-unplugged FL|FR|RL|RR on|off (on: both lines read their pull-ups)") == 0) {
			encoder_set_unplugged(&s->enc[w], on);
			snprintf(reply, len, "ok encoder-unplugged %s %s", wheel_names[w], on ? "on" : "off");
		}
	} else {
		return 0;
	}
	return 1;
}

// battery VOLTS, brownout logic|pca MS, floor WHEEL MM
static int power_command(sim_t *s, const char *cmd, int argc, char **argv, char *reply, int len)
{
	double v;
	if (strcmp(cmd, "battery") == 0) {
		if (argc != 2 || parse_number(argv[1], 0, 30, &v) < 0) {
			snprintf(reply, len, "error usage: battery VOLTS (0..30: the pack's open-circuit "
			         "voltage; on its curve it sets the state of charge)");
			return 1;
		}
		power_set_battery(&s->body.power, &s->params, v);
		snprintf(reply, len, "ok battery %g", v);
	} else if (strcmp(cmd, "brownout") == 0) {
		int logic = argc == 3 && strcmp(argv[1], "logic") == 0;
		int pca = argc == 3 && strcmp(argv[1], "pca") == 0;
		if ((!logic && !pca) || parse_number(argv[2], 0, 60000, &v) < 0) {
			snprintf(reply, len, "error usage: brownout logic|pca MS (0..60000: the rail is "
			         "low for MS milliseconds)");
			return 1;
		}
		avr_cycle_count_t until = sim_cycle(s) + (avr_cycle_count_t)(v * 1e-3 * s->freq + 0.5);
		if (logic)
			s->logic_low_until = until;
		else
			s->pca_low_until = until;
		snprintf(reply, len, "ok brownout %s %g", argv[1], v);
	} else if (strcmp(cmd, "floor") == 0) {
		int w;
		if (wheel_and_number(argc, argv, -50, 50, &w, &v, reply, len,
		                     "floor FL|FR|RL|RR MM (-50..50: a bump (+) or dip (-) under that "
		                     "wheel; 0 is flat)") == 0) {
			s->faults.floor_mm[w] = v;
			snprintf(reply, len, "ok floor %s %g", wheel_names[w], v);
		}
	} else {
		return 0;
	}
	return 1;
}

// Execute one command line; write the reply (without newline) into reply.
// Scripted commands (--faults) count unplug's SECONDS in simulated time.
void control_command(sim_t *s, char *line, char *reply, int len, int scripted)
{
	char *argv[6] = { 0 };
	int argc = 0;
	for (char *tok = strtok(line, " \t\r"); tok && argc < 6; tok = strtok(NULL, " \t\r"))
		argv[argc++] = tok;
	if (argc == 0) {
		snprintf(reply, len, "error empty command");
		return;
	}
	const char *cmd = argv[0];
	if (encoder_command(s, cmd, argc, argv, reply, len) ||
	    power_command(s, cmd, argc, argv, reply, len))
		return;
	if (strcmp(cmd, "stall") == 0 || strcmp(cmd, "encoder-dead") == 0) {
		int w = argc == 3 ? wheel_by_name(argv[1]) : -1;
		int on = argc == 3 ? parse_on_off(argv[2]) : -1;
		if (w < 0 || on < 0) {
			snprintf(reply, len, "error usage: %s FL|FR|RL|RR on|off", cmd);
			return;
		}
		if (cmd[0] == 's') {
			s->faults.held[w] = on; // jammed: the physics holds the wheel at 0
			s->faults.held_omega[w] = 0;
		} else {
			encoder_set_dead(&s->enc[w], on); // the lines freeze; counts meanwhile are lost
		}
		snprintf(reply, len, "ok %s %s %s", cmd, wheel_names[w], on ? "on" : "off");
	} else if (strcmp(cmd, "hand") == 0) {
		int w = argc == 3 ? wheel_by_name(argv[1]) : -1;
		double rate = 0;
		int off = argc == 3 && strcmp(argv[2], "off") == 0;
		if (w < 0 || (!off && parse_number(argv[2], -20000, 20000, &rate) < 0)) {
			snprintf(reply, len, "error usage: hand FL|FR|RL|RR RATE|off "
			         "(RATE ticks/s wheel-forward, -20000..20000)");
			return;
		}
		s->faults.held[w] = !off;
		s->faults.held_omega[w] = rate * 6.283185307179586 / s->params.encoder_cpr;
		if (off)
			snprintf(reply, len, "ok hand %s off", wheel_names[w]);
		else
			snprintf(reply, len, "ok hand %s %g", wheel_names[w], rate);
	} else if (strcmp(cmd, "traction") == 0) {
		int w = argc == 3 ? wheel_by_name(argv[1]) : -1;
		double f;
		if (w < 0 || parse_number(argv[2], 0, 3, &f) < 0) {
			snprintf(reply, len, "error usage: traction FL|FR|RL|RR FACTOR (0..3: x the floor's "
			         "mu; above 1 carpet or rubber)");
			return;
		}
		s->faults.traction[w] = f;
		snprintf(reply, len, "ok traction %s %g", wheel_names[w], f);
	} else if (strcmp(cmd, "payload") == 0) {
		double kg;
		if (argc != 2 || parse_number(argv[1], 0, 20, &kg) < 0) {
			snprintf(reply, len, "error usage: payload KG (0..20)");
			return;
		}
		s->faults.payload_kg = kg;
		snprintf(reply, len, "ok payload %g", kg);
	} else if (strcmp(cmd, "lift") == 0) {
		int on = argc == 2 ? parse_on_off(argv[1]) : -1;
		if (on < 0) {
			snprintf(reply, len, "error usage: lift on|off");
			return;
		}
		robot_set_lifted(&s->body, &s->faults, on);
		snprintf(reply, len, "ok lift %s", on ? "on" : "off");
	} else if (strcmp(cmd, "wiring") == 0) {
		wiring_command(s, argc, argv, reply, len);
	} else if (strcmp(cmd, "i2c") == 0 && argc == 3 && strcmp(argv[1], "hang") == 0) {
		static const char *const modes[] = { "off", "on", "stuck" }; // enum bus_hang
		int mode = -1;
		for (int i = 0; i < 3; i++)
			if (strcmp(argv[2], modes[i]) == 0)
				mode = i;
		if (mode < 0) {
			snprintf(reply, len, "error usage: i2c hang on|off|stuck");
			return;
		}
		if (!s->bus.twi) {
			snprintf(reply, len, "error i2c hang unavailable (TWI unit not found)");
			return;
		}
		i2c_bus_set_hang(s, mode);
		snprintf(reply, len, "ok i2c hang %s", modes[mode]);
	} else if (strcmp(cmd, "i2c") == 0) {
		if (argc != 2 || (strcmp(argv[1], "on") && strcmp(argv[1], "off"))) {
			snprintf(reply, len, "error usage: i2c on|off, i2c hang on|off|stuck");
			return;
		}
		s->pca.nack_all = strcmp(argv[1], "off") == 0;
		// when it took effect: a host reading the clock afterwards may be late
		snprintf(reply, len, "ok i2c %s t=%.6f", argv[1], sim_seconds(s));
	} else if (strcmp(cmd, "bootloader") == 0) {
		char *end;
		double secs = argc == 2 ? strtod(argv[1], &end) : -1;
		if (argc != 2 || *end || secs < 0 || secs > 60) {
			snprintf(reply, len, "error usage: bootloader SECONDS (0..60)");
			return;
		}
		if (!s->mcu.optiboot) {
			snprintf(reply, len, "error no bootloader (--no-bootloader)");
			return;
		}
		s->mcu.bootloader_s = secs;
		snprintf(reply, len, "ok bootloader %g", secs);
	} else if (strcmp(cmd, "noise") == 0 || strcmp(cmd, "drop") == 0) {
		double r;
		if (argc != 2 || parse_rate(argv[1], &r) < 0) {
			snprintf(reply, len, "error usage: %s RATE (0..1 per byte)", cmd);
			return;
		}
		if (cmd[0] == 'n')
			s->noise_rate = r;
		else
			s->drop_rate = r;
		snprintf(reply, len, "ok %s %g", cmd, r);
	} else if (strcmp(cmd, "unplug") == 0) {
		char *end;
		double secs = argc == 2 ? strtod(argv[1], &end) : -1;
		if (argc != 2 || *end || secs < 0 || secs > 3600) {
			snprintf(reply, len, "error usage: unplug SECONDS");
			return;
		}
		link_unplug(s, secs, scripted);
		snprintf(reply, len, "ok unplug %g", secs);
	} else if (strcmp(cmd, "reset") == 0) {
		s->mcu.reset_request = RESET_POWER; // done by the main loop before the next chunk
		snprintf(reply, len, "ok reset");
	} else if (strcmp(cmd, "stats") == 0) {
		int n = snprintf(reply, len, "ok ");
		stats_json(s, reply + n, len - n);
	} else if (strcmp(cmd, "params") == 0) {
		int n = snprintf(reply, len, "ok ");
		params_json(s, reply + n, len - n);
	} else if (strcmp(cmd, "truth") == 0) {
		int n = snprintf(reply, len, "ok ");
		truth_json(s, reply + n, len - n);
	} else if (strcmp(cmd, "quit") == 0) {
		s->quit = 1;
		snprintf(reply, len, "ok quit");
	} else {
		snprintf(reply, len, "error unknown command: %s", cmd);
	}
}

static void client_drop(sim_t *s, int i)
{
	close(s->client_fd[i]);
	s->client_fd[i] = -1;
	s->client_len[i] = 0;
}

void control_service(sim_t *s, struct pollfd *fds, int n)
{
	if (s->control_fd < 0)
		return;
	for (int k = 0; k < n; k++) {
		if (!fds[k].revents)
			continue;
		if (fds[k].fd == s->control_fd) {
			int c = accept4(s->control_fd, NULL, NULL, SOCK_CLOEXEC);
			if (c < 0)
				continue;
			int slot = -1;
			for (int i = 0; i < MAX_CLIENTS; i++)
				if (s->client_fd[i] < 0)
					slot = i;
			if (slot < 0) {
				close(c);
				continue;
			}
			s->client_fd[slot] = c;
			s->client_len[slot] = 0;
			continue;
		}
		for (int i = 0; i < MAX_CLIENTS; i++) {
			if (s->client_fd[i] != fds[k].fd)
				continue;
			char *buf = s->client_buf[i];
			int room = (int)sizeof s->client_buf[i] - 1 - s->client_len[i];
			ssize_t r = room > 0 ? read(s->client_fd[i], buf + s->client_len[i], room) : 0;
			if (r <= 0) {
				client_drop(s, i);
				break;
			}
			s->client_len[i] += (int)r;
			buf[s->client_len[i]] = 0;
			char *nl;
			while (s->client_fd[i] >= 0 && (nl = memchr(buf, '\n', s->client_len[i]))) {
				static char reply[16384];
				*nl = 0;
				control_command(s, buf, reply, sizeof reply - 2, 0);
				strcat(reply, "\n");
				// replies are short; a client that does not read them is dropped
				if (write(s->client_fd[i], reply, strlen(reply)) < 0) {
					client_drop(s, i);
					break;
				}
				int used = (int)(nl - buf) + 1;
				memmove(buf, nl + 1, s->client_len[i] - used);
				s->client_len[i] -= used;
				buf[s->client_len[i]] = 0;
			}
			if (s->client_fd[i] >= 0 && s->client_len[i] >= (int)sizeof s->client_buf[i] - 1)
				client_drop(s, i); // line too long
			break;
		}
	}
}
