// The plant around the MCU: every millisecond of sim time it reads what the
// PCA9685 drives, routes it through the wiring (faults included) to the four
// motors, steps the physics (model.h) and sets the encoders moving at the
// wheels' new speeds. It also writes the ground truth.
#include <math.h>
#include <string.h>

#include "sim.h"

#define PHYSICS_HZ 1000  // model step (sim time); encoder edges are exact in between
#define TRUTH_HZ 100     // ground truth lines per sim second
#define TWO_PI 6.283185307179586

// Shield output (PWM equivalent -255..255, shaft sign, and mode) -> the
// command the motor of `wheel` gets, in the model's wheel-forward sign.
static void motor_command(sim_t *s, int wheel)
{
	int src = s->wiring.motor_source[wheel];
	double duty;
	int mode;
	pca9685_motor_output(s, src, &duty, &mode);
	s->shield_duty[src] = duty;
	if (s->wiring.motor_reversed[wheel])
		duty = -duty;
	motor_cmd_t *c = &s->cmd[wheel];
	c->mode = mode == DRIVE_BRAKE ? MOTOR_BRAKE : mode == DRIVE_COAST ? MOTOR_COAST : MOTOR_DRIVE;
	// PWM 255 = 4080/4096 of the period (see params_pwm_duty)
	c->duty = c->mode == MOTOR_DRIVE ? s->params.wheel[wheel].shaft_sign * duty / 256.0 : 0.0;
}

// What the encoder's magnet turns at, in its counts: A leading B is positive.
static double encoder_counts_per_s(sim_t *s, int wheel)
{
	return s->board.encoder_sign * s->params.wheel[wheel].shaft_sign *
	       s->body.wheel[wheel].omega * s->params.encoder_cpr / TWO_PI;
}

static void write_truth(sim_t *s)
{
	char line[2048];
	if (!s->truth)
		return;
	truth_json(s, line, sizeof line);
	s->pace_behind_s = 0;
	fputs(line, s->truth);
	fputc('\n', s->truth);
	fflush(s->truth);
}

static avr_cycle_count_t physics_timer(struct avr_t *avr, avr_cycle_count_t when, void *param)
{
	sim_t *s = param;
	avr_cycle_count_t now = avr->cycle;
	(void)when;
	for (int i = 0; i < WHEEL_COUNT; i++) {
		encoder_advance(&s->enc[i], now); // edges up to now at the old speed
		motor_command(s, i);
	}
	s->faults.logic_low = s->logic_low_until > now;
	robot_step(&s->body, &s->params, &s->faults, s->cmd, 1.0 / PHYSICS_HZ);
	for (int i = 0; i < WHEEL_COUNT; i++)
		encoder_set_rate(&s->enc[i], encoder_counts_per_s(s, i));
	sim_power_check(s);

	avr_cycle_count_t abs_now = sim_cycle(s);
	if (abs_now >= s->next_truth_cycle) {
		write_truth(s);
		s->next_truth_cycle += s->freq / TRUTH_HZ;
		if (s->next_truth_cycle <= abs_now)
			s->next_truth_cycle = abs_now + s->freq / TRUTH_HZ;
	}
	return now + s->freq / PHYSICS_HZ;
}

void plant_init(sim_t *s)
{
	robot_faults_clear(&s->faults);
	robot_init(&s->body, &s->params);
	memset(&s->wiring, 0, sizeof s->wiring);
	for (int i = 0; i < WHEEL_COUNT; i++)
		s->wiring.motor_source[i] = i;
	encoders_init(s);
}

void plant_attach(sim_t *s)
{
	encoders_attach(s);
	avr_cycle_timer_cancel(s->avr, physics_timer, s);
	avr_cycle_timer_register(s->avr, s->freq / PHYSICS_HZ, physics_timer, s);
}

// "wiring swap-motors A B on|off": A's motor hangs on B's shield output and
// the other way round. Refused when either wheel is in another swap.
int plant_set_swap(sim_t *s, int a, int b, int on)
{
	wiring_t *wr = &s->wiring;
	if (a == b)
		return -1;
	if (on) {
		if (wr->motor_source[a] != a || wr->motor_source[b] != b)
			return -1;
		wr->motor_source[a] = b;
		wr->motor_source[b] = a;
	} else {
		if (wr->motor_source[a] != b || wr->motor_source[b] != a)
			return -1;
		wr->motor_source[a] = a;
		wr->motor_source[b] = b;
	}
	return 0;
}

// The physical parameters, so that tests can derive their tolerances from them.
int params_json(sim_t *s, char *buf, int len)
{
	const robot_params_t *p = &s->params;
	int n = snprintf(buf, len,
		"{\"description\": \"%s\", \"mass\": %g, \"yaw_inertia\": %g, \"cog_height\": %g, "
		"\"payload_height\": %g, \"half_wheelbase\": %g, \"half_track\": %g, "
		"\"wheel_radius\": %g, \"mu\": %g, \"creep_ratio\": %g, \"creep_speed\": %g, "
		"\"roller_resistance\": %g, \"roller_creep\": %g, \"wheel_stiffness\": %g, "
		"\"traction_cap\": %.6f, \"battery_v\": %g, \"battery_r\": %g, "
		"\"battery_capacity_as\": %g, \"encoder_cpr\": %g, \"gear_ratio\": %g, "
		"\"efficiency_forward\": %g, \"efficiency_back_driven\": %g, "
		"\"driver\": {\"peak_a\": %g, \"average_a\": %g, \"shutdown_c\": %g}, "
		"\"power\": {\"regulator_v\": %g, \"dropout_v\": %g, \"bod_v\": %g, "
		"\"reset_timeout_s\": %g, \"pca_min_v\": %g}, "
		"\"link\": {\"baud\": %g, \"bridge_baud\": %.1f}, "
		"\"shaft_sign\": [%d, %d, %d, %d], "
		"\"top_rate_ticks_s\": [%g, %g, %g, %g], \"dead_zone_pwm\": [%g, %g, %g, %g], "
		"\"wheels\": [",
		s->desc.path, p->mass, p->yaw_inertia, p->cog_height, p->payload_height,
		p->half_wheelbase, p->half_track,
		(p->wheel[0].radius + p->wheel[1].radius + p->wheel[2].radius + p->wheel[3].radius) / 4,
		p->mu, p->creep_ratio, p->creep_speed, p->roller_resistance, p->roller_creep,
		p->wheel_stiffness, params_traction_cap(p, p->mu), p->battery.initial_ocv,
		p->battery.r_ohm, p->battery.capacity_as, p->encoder_cpr, p->gear_ratio,
		p->eff_forward, p->eff_back, p->driver.peak_a, p->driver.average_a,
		p->driver.shutdown_c, p->power.regulator_v, p->power.dropout_v, p->power.bod_v,
		p->power.reset_timeout_s, p->power.pca_min_v, s->board.link_baud, s->board.bridge_baud,
		p->wheel[0].shaft_sign, p->wheel[1].shaft_sign, p->wheel[2].shaft_sign,
		p->wheel[3].shaft_sign, p->wheel[0].free_speed_ticks_s, p->wheel[1].free_speed_ticks_s,
		p->wheel[2].free_speed_ticks_s, p->wheel[3].free_speed_ticks_s,
		p->wheel[0].dead_zone_pwm, p->wheel[1].dead_zone_pwm, p->wheel[2].dead_zone_pwm,
		p->wheel[3].dead_zone_pwm);
	for (int i = 0; i < WHEEL_COUNT && n < len; i++) {
		const wheel_params_t *w = &p->wheel[i];
		n += snprintf(buf + n, len - n,
		              "%s{\"name\": \"%s\", \"position\": [%g, %g], \"radius\": %g, "
		              "\"locked_dir\": [%.6f, %.6f], \"free_dir\": [%.6f, %.6f], "
		              "\"roll_dir\": [%g, %g], \"channels\": [%d, %d, %d], "
		              "\"encoder_pins\": [\"P%c%d\", \"P%c%d\"]}",
		              i ? ", " : "", model_wheel_names[i], w->pos[0], w->pos[1], w->radius,
		              w->locked_dir[0], w->locked_dir[1], w->free_dir[0], w->free_dir[1],
		              w->roll_dir[0], w->roll_dir[1], s->board.channels[i][0],
		              s->board.channels[i][1], s->board.channels[i][2], s->board.enc_port[i],
		              s->board.enc_a[i], s->board.enc_port[i], s->board.enc_b[i]);
	}
	if (n < len)
		n += snprintf(buf + n, len - n, "], \"motors\": [");
	for (int i = 0; i < WHEEL_COUNT && n < len; i++) {
		const motor_params_t *m = &p->motor[i];
		n += snprintf(buf + n, len - n,
		              "%s{\"r_ohm\": %.4f, \"ke\": %.5f, \"kt\": %.5f, \"kt_back\": %.5f, "
		              "\"inertia\": %g, \"coulomb\": %.5f, \"viscous\": %g}", i ? ", " : "",
		              m->r_ohm, m->ke, m->kt_forward, m->kt_back, m->inertia, m->coulomb,
		              m->viscous);
	}
	if (n < len)
		n += snprintf(buf + n, len - n, "]}");
	return n;
}

#define FOUR "[%.1f, %.1f, %.1f, %.1f]"
#define FOUR0 "[%.0f, %.0f, %.0f, %.0f]"
#define FOUR3 "[%.3f, %.3f, %.3f, %.3f]"
#define FOUR4 "[%.4f, %.4f, %.4f, %.4f]"
#define EACH(expr) (expr(0)) + 0.0, (expr(1)) + 0.0, (expr(2)) + 0.0, (expr(3)) + 0.0

int truth_json(sim_t *s, char *buf, int len)
{
	const robot_state_t *b = &s->body;
	const robot_params_t *p = &s->params;
	double vx, vy, wz;
	robot_body_twist(b, &vx, &vy, &wz);
	double ticks_per_rad = p->encoder_cpr / TWO_PI;
	long long ticks[WHEEL_COUNT];
	for (int i = 0; i < WHEEL_COUNT; i++)
		ticks[i] = (long long)(s->board.encoder_sign * p->wheel[i].shaft_sign * s->enc[i].count);
#define RATE(i) b->wheel[i].omega * ticks_per_rad
#define WHEEL_TICKS(i) floor(b->wheel[i].angle * ticks_per_rad + 0.5)
#define DUTY(i) (s->cmd[i].mode == MOTOR_DRIVE ? s->cmd[i].duty * 256.0 : 0.0)
#define SLIP(i) b->wheel[i].slip
#define CURRENT(i) b->wheel[i].current
#define LOAD(i) b->wheel[i].normal
	return snprintf(buf, len,
		"{\"t\": %.6f, \"x\": %.6f, \"y\": %.6f, \"theta\": %.6f, "
		"\"vx\": %.5f, \"vy\": %.5f, \"wz\": %.5f, "
		"\"ticks\": [%lld, %lld, %lld, %lld], \"wheel_ticks\": " FOUR0 ", "
		"\"wheel_rate\": " FOUR ", \"duty\": " FOUR ", "
		"\"slip\": " FOUR4 ", \"current\": " FOUR3 ", \"load\": " FOUR3 ", "
		"\"battery_v\": %.3f, \"logic_v\": %.3f, \"soc\": %.5f, \"behind_s\": %.4f}",
		sim_seconds(s), b->x, b->y, b->theta, vx, vy, wz,
		ticks[0], ticks[1], ticks[2], ticks[3], EACH(WHEEL_TICKS),
		EACH(RATE), EACH(DUTY), EACH(SLIP), EACH(CURRENT), EACH(LOAD), b->power.battery_v,
		b->power.logic_v, b->power.soc, s->pace_behind_s);
}
