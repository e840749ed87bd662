#include "robot.h"
#include "../config.h"
#include "calibration.h"
#include "kinematics.h"
#include "motion_profile.h"
#include "pid.h"
#include "port.h"
#include "reply.h"

namespace {

const uint8_t kStallTicks = uint8_t(STALL_TIMEOUT_US / CONTROL_PERIOD_US); // 250 fits uint8

// Per-mode data. Only one mode runs at a time, so they share memory.
struct MoveData {
  uint8_t direction;
  int8_t turn_sign;          // -1 for TURN with negative ticks, else +1
  uint8_t still_ticks[4];    // control periods without progress, per wheel
  int32_t best[4];           // largest |count| seen, per wheel
  int32_t progress;          // mean |count| of driven wheels at the last tick
  uint32_t start_us;
};
struct VelocityData {
  int16_t target[3];         // vx, vy, wz as commanded (already clamped)
  uint32_t last_command_us;  // watchdog: last valid VEL
  int32_t odom_base[4];
  uint32_t odom_us;          // when odom_base was read
  uint8_t still_ticks[4];    // control periods a wheel asked to turn did not
};
struct TestData {
  bool motor_test;           // TMOTOR (else TENC)
  uint8_t wheel;
  int16_t pwm;
};
union ModeData {
  MoveData move;
  VelocityData velocity;
  TestData test;
  CalibrationRun calibration;
};

struct Robot {
  uint8_t state;
  uint8_t i2c_failures;      // consecutive failed motor writes
  uint8_t fresh_pid;         // bit per wheel: PID starts from its feed-forward
  uint8_t unbraked;          // bit per wheel: its last brake write failed
  int16_t pwm[4];            // last PWM written per wheel
  int16_t last_rate[4];      // encoder delta of the last control period
  int32_t prev_counts[4];    // counts at the last control tick
  uint32_t slow_due_us;      // next 1 Hz event (idle ENC, Moving: remain)
  ModeData mode;
  Calibration calibration;
};
Robot robot;
MoveProfile profile;
Pid pid[4];

// |v|, saturating: INT32_MIN (a legal TURN tick count) has no positive twin.
const int32_t kInt32Max = 0x7FFFFFFF;
int32_t magnitude(int32_t v) { return v >= 0 ? v : (v < -kInt32Max ? kInt32Max : -v); }
// a - b without signed overflow (wraps like the hardware counters would).
int32_t difference(int32_t a, int32_t b) { return int32_t(uint32_t(a) - uint32_t(b)); }
bool due(uint32_t now, uint32_t deadline) { return int32_t(now - deadline) >= 0; }

void write_motor(uint8_t wheel, int16_t pwm, bool count_failure) {
  robot.pwm[wheel] = pwm;
  const bool ok = port_set_motor(wheel, pwm);
  const uint8_t bit = uint8_t(1u << wheel);
  if (ok) robot.unbraked &= uint8_t(~bit);
  else if (pwm == 0) robot.unbraked |= bit;
  // Once the limit is reached the count sticks (a later success does not
  // hide the fault) until the fault is handled or STOP clears it.
  if (!count_failure || robot.i2c_failures >= I2C_FAULT_LIMIT) return;
  if (ok) robot.i2c_failures = 0;
  else ++robot.i2c_failures;
}

void brake_all() {
  for (uint8_t w = 0; w < 4; ++w) write_motor(w, 0, false);
}

void enter(uint8_t state, uint32_t now) {
  robot.state = state;
  robot.slow_due_us = now + IDLE_ENC_PERIOD_US;
}

void fail(const FlashStr *message, uint32_t now) {
  brake_all();
  reply_line(message);
  enter(STATE_ERROR, now);
}

// Enters ERROR when the motor writes have failed too often in a row.
void check_i2c(uint32_t now) {
  if (robot.i2c_failures >= I2C_FAULT_LIMIT && robot.state != STATE_ERROR) {
    fail(FS("ERROR: I2C fault"), now);
  }
}

int8_t wheel_sign(uint8_t wheel) {
  return int8_t(direction_sign(robot.mode.move.direction, wheel) * robot.mode.move.turn_sign);
}

// Open-loop PWM estimate for a wheel rate, from its calibrated dead zone and
// max rate; the PID only corrects what this misses.
float feedforward(uint8_t wheel, float rate) {
  if (rate == 0.0f) return 0.0f;
  const Calibration &cal = robot.calibration;
  const float max_rate = float(rate > 0 ? cal.max_fwd[wheel] : cal.max_rev[wheel]);
  const float dead_zone = float(cal.dead_zone[wheel]);
  const float size = rate > 0 ? rate : -rate;
  float pwm = dead_zone + size * (255.0f - dead_zone) / (max_rate > 0 ? max_rate : 1.0f);
  if (pwm > 255.0f) pwm = 255.0f;
  return rate > 0 ? pwm : -pwm;
}

void drive_pid(uint8_t wheel, float rate) {
  const float measured = float(robot.last_rate[wheel]);
  const float ff = feedforward(wheel, rate);
  if (robot.fresh_pid & (1u << wheel)) {
    // A new move or the first VEL: integral zeroed, derivative history taken
    // from the current rate (no stale delta), so the output is ff + P.
    pid[wheel].reset(measured);
    robot.fresh_pid &= uint8_t(~(1u << wheel));
  }
  const float out = pid[wheel].update(rate, measured, ff);
  // Round to the nearest PWM step.
  write_motor(wheel, int16_t(out < 0 ? out - 0.5f : out + 0.5f), true);
}

void start_move(const Command &command, uint32_t now) {
  // How fast the wheels already turn the new move's way (preemption): mean of
  // the driven wheels' last rates in their new directions.
  const uint8_t direction = command.kind;
  const int8_t turn_sign = command.arg[1] < 0 ? -1 : 1;
  float initial_rate = 0;
  uint8_t driven = 0;
  for (uint8_t w = 0; w < 4; ++w) {
    const int8_t sign = int8_t(direction_sign(direction, w) * turn_sign);
    if (sign == 0) continue;
    initial_rate += float(sign * robot.last_rate[w]);
    ++driven;
  }
  if (driven > 0) initial_rate /= float(driven);
  port_zero_encoders();
  for (uint8_t w = 0; w < 4; ++w) {
    robot.prev_counts[w] = 0;
    robot.last_rate[w] = 0;
  }
  reply_line(FS("ENC_RESET"));
  reply_text(FS("MOVE cmd: dir="));
  reply_uint(command.kind);
  reply_text(FS(" spd="));
  reply_int(command.arg[0]);
  reply_text(FS(" ticks="));
  reply_int(command.arg[1]);
  reply_end();

  MoveData &move = robot.mode.move;
  move.direction = direction;
  move.turn_sign = turn_sign;
  move.progress = 0;
  move.start_us = now;
  // Cruise is limited by the slowest driven wheel in its own direction.
  float top_rate = 0;
  bool first = true;
  for (uint8_t w = 0; w < 4; ++w) {
    move.still_ticks[w] = 0;
    move.best[w] = 0;
    const int8_t sign = wheel_sign(w);
    if (sign == 0) continue;
    const float rate = float(sign > 0 ? robot.calibration.max_fwd[w] : robot.calibration.max_rev[w]);
    if (first || rate < top_rate) top_rate = rate;
    first = false;
  }
  profile.start(uint8_t(command.arg[0]), magnitude(command.arg[1]), top_rate, initial_rate);
  robot.fresh_pid = 0x0F;
  enter(STATE_MOVING, now);
  robot.slow_due_us = now + MOVING_REPORT_PERIOD_US;
  reply_line(FS("OK"));
}

void stall(uint8_t wheel, int32_t position, uint32_t now) {
  brake_all();
  reply_text(FS("STALL,"));
  reply_wheel(wheel);
  reply_text(FS(",pos="));
  reply_int(position);
  reply_end();
  fail(FS("ERROR: Stalled"), now);
}

void move_tick(const int32_t counts[4], uint32_t now) {
  MoveData &move = robot.mode.move;
  uint32_t sum = 0;
  uint8_t driven = 0;
  for (uint8_t w = 0; w < 4; ++w) {
    if (wheel_sign(w) == 0) continue;
    const int32_t size = magnitude(counts[w]);
    // Capped so four of them cannot overflow the sum (2^30 ticks = 62 km).
    sum += uint32_t(size > 0x3FFFFFFF ? 0x3FFFFFFF : size);
    ++driven;
    if (size > move.best[w]) {
      move.best[w] = size;
      move.still_ticks[w] = 0;
    } else if (++move.still_ticks[w] >= kStallTicks) {
      stall(w, counts[w], now);
      return;
    }
  }
  move.progress = int32_t(sum / driven);
  if (profile.done(move.progress)) {
    brake_all();
    reply_line(FS("DONE"));
    enter(STATE_IDLE, now);
    return;
  }
  if (due(now, move.start_us + MOVE_TIMEOUT_US)) {
    fail(FS("ERROR: Timeout"), now);
    return;
  }
  const float rate = profile.rate(move.progress);
  for (uint8_t w = 0; w < 4; ++w) {
    const int8_t sign = wheel_sign(w);
    if (sign == 0) write_motor(w, 0, true);
    else drive_pid(w, sign * rate);
  }
}

// Slowest wheel rate (ticks/period) that must show progress: below it a
// wheel may legitimately creep for seconds inside its dead zone.
const float kStallMinRate = 1.0f;

void velocity_tick(const int32_t counts[4], uint32_t now) {
  VelocityData &vel = robot.mode.velocity;
  if (due(now, vel.last_command_us + VEL_WATCHDOG_US)) {
    fail(FS("ERROR: Watchdog"), now);
    return;
  }
  float rates[4];
  kin::inverse(vel.target[0], vel.target[1], vel.target[2], rates);
  kin::saturate(rates, robot.calibration.max_fwd, robot.calibration.max_rev);
  for (uint8_t w = 0; w < 4; ++w) {
    // Stall protection beyond the reference (which watches position moves only):
    // a blocked wheel would otherwise be driven at full PWM for as long as VEL flows.
    const float rate = rates[w];
    const bool asked = rate >= kStallMinRate || rate <= -kStallMinRate;
    const bool moving = rate > 0 ? robot.last_rate[w] > 0 : robot.last_rate[w] < 0;
    if (!asked || moving) vel.still_ticks[w] = 0;
    else if (++vel.still_ticks[w] >= kStallTicks) {
      stall(w, counts[w], now);
      return;
    }
  }
  for (uint8_t w = 0; w < 4; ++w) drive_pid(w, rates[w]);
}

void handle_velocity(const Command &command, uint32_t now) {
  VelocityData &vel = robot.mode.velocity;
  if (robot.state != STATE_VELOCITY) {
    if (robot.state == STATE_MOVING) reply_line(FS("DONE"));
    // First VEL: the PIDs start fresh, integrals zeroed and derivative history
    // from the current rates (no PWM spike), from IDLE and from a move alike;
    // the odometry baseline is the current count. No encoder reset.
    robot.fresh_pid = 0x0F;
    port_read_encoders(vel.odom_base);
    vel.odom_us = port_micros();
    for (uint8_t w = 0; w < 4; ++w) vel.still_ticks[w] = 0;
    enter(STATE_VELOCITY, now);
    reply_line(FS("OK"));
  }
  vel.target[0] = int16_t(command.arg[0]);
  vel.target[1] = int16_t(command.arg[1]);
  vel.target[2] = int16_t(command.arg[2]);
  vel.last_command_us = now;
}

void start_test(const Command &command, uint32_t now) {
  TestData &test = robot.mode.test;
  const bool motor_test = command.kind == CMD_TMOTOR;
  if (robot.state == STATE_IDLE) {
    port_zero_encoders();
    for (uint8_t w = 0; w < 4; ++w) robot.prev_counts[w] = 0;
    reply_line(FS("ENC_RESET"));
    test.motor_test = motor_test;
    enter(STATE_TESTING, now);
  } else if (test.wheel != uint8_t(command.arg[0])) {
    write_motor(test.wheel, 0, true); // retarget: the previous motor stops
  }
  if (!motor_test) {
    reply_line(FS("TENC,started"));
    return;
  }
  test.wheel = uint8_t(command.arg[0]);
  test.pwm = int16_t(command.arg[1]);
  reply_text(FS("TMOTOR,"));
  reply_wheel(test.wheel);
  reply_text(FS(",pwm:"));
  reply_int(test.pwm);
  reply_end();
  write_motor(test.wheel, test.pwm, true);
}

bool busy_for_motion(uint8_t state) {
  return state == STATE_CALIBRATING || state == STATE_TESTING || state == STATE_ERROR;
}

} // namespace

Calibration &robot_calibration() { return robot.calibration; }
RobotState robot_state() { return RobotState(robot.state); }

void robot_drive(uint8_t wheel, int16_t pwm) { write_motor(wheel, pwm, true); }

void robot_init(uint32_t now) {
  const Calibration saved = robot.calibration;
  robot = Robot();
  robot.calibration = saved;
  for (uint8_t w = 0; w < 4; ++w) {
    pid[w].configure(float(PID_KP) / PID_GAIN_SCALE, float(PID_KI) / PID_GAIN_SCALE,
                     float(PID_KD) / PID_GAIN_SCALE, -255.0f, 255.0f);
  }
  robot.state = STATE_IDLE;
  robot.slow_due_us = now; // first idle ENC right after the banner
}

void robot_command(const Command &command, uint32_t now) {
  const uint8_t kind = command.kind;
  const uint8_t state = robot.state;
  if (kind == CMD_STOP) {
    brake_all();
    if (state == STATE_CALIBRATING) reply_line(FS("CALIB,aborted"));
    robot.i2c_failures = 0;
    enter(STATE_IDLE, now);
    reply_line(FS("DONE"));
    return;
  }
  if (kind == CMD_READ) {
    int32_t counts[4];
    port_read_encoders(counts);
    for (uint8_t w = 0; w < 4; ++w) {
      reply_int(counts[w]);
      reply_end();
    }
    return;
  }
  if (command_is_move(kind) || kind == CMD_VEL) {
    if (busy_for_motion(state)) {
      reply_line(FS("BUSY"));
      return;
    }
    if (kind == CMD_VEL) {
      handle_velocity(command, now);
    } else {
      if (state == STATE_MOVING || state == STATE_VELOCITY) reply_line(FS("DONE"));
      start_move(command, now);
    }
    check_i2c(now);
    return;
  }
  // CALIB, TMOTOR, TENC start only from IDLE; TMOTOR may retarget a TMOTOR.
  const bool retarget = kind == CMD_TMOTOR && state == STATE_TESTING && robot.mode.test.motor_test;
  if (state != STATE_IDLE && !retarget) {
    reply_line(FS("BUSY"));
    return;
  }
  if (kind == CMD_CALIB) {
    enter(STATE_CALIBRATING, now);
    calib_start(robot.mode.calibration);
  } else {
    start_test(command, now);
  }
  check_i2c(now);
}

void robot_control_tick(uint32_t now) {
  int32_t counts[4];
  port_read_encoders(counts);
  for (uint8_t w = 0; w < 4; ++w) {
    const int32_t delta = difference(counts[w], robot.prev_counts[w]);
    robot.last_rate[w] = int16_t(delta > 32767 ? 32767 : (delta < -32767 ? -32767 : delta));
    robot.prev_counts[w] = counts[w];
  }
  switch (robot.state) {
  case STATE_MOVING:
    move_tick(counts, now);
    break;
  case STATE_VELOCITY:
    velocity_tick(counts, now);
    break;
  case STATE_CALIBRATING:
    if (calib_tick(robot.mode.calibration, counts, robot.calibration)) {
      brake_all();
      reply_line(FS("DONE"));
      enter(STATE_IDLE, now);
    }
    break;
  case STATE_TESTING:
    if (robot.mode.test.motor_test) write_motor(robot.mode.test.wheel, robot.mode.test.pwm, true);
    break;
  default:
    break;
  }
  // Where no motor should turn, a brake lost to a failed transfer is retried
  // every tick until the chip has taken it. Outside ERROR the retries count as
  // transfers, so a bus still dead after STOP is reported again, not hidden.
  const bool motors_off = robot.state == STATE_IDLE || robot.state == STATE_ERROR ||
                          (robot.state == STATE_TESTING && !robot.mode.test.motor_test);
  if (motors_off && robot.unbraked != 0) {
    for (uint8_t w = 0; w < 4; ++w) {
      if (robot.unbraked & (1u << w)) write_motor(w, 0, robot.state != STATE_ERROR);
    }
  }
  check_i2c(now);
}

void robot_telemetry_tick(uint32_t now) {
  int32_t counts[4];
  port_read_encoders(counts);
  // The control tick before this one may have spent milliseconds on the I2C
  // bus: stamp the counts with the time they were read, not the time the tick
  // was due, or a steady speed reports alternating ODOM values.
  const uint32_t sampled = port_micros();
  const uint8_t state = robot.state;
  if (state == STATE_VELOCITY) {
    VelocityData &vel = robot.mode.velocity;
    int32_t deltas[4];
    for (uint8_t w = 0; w < 4; ++w) {
      deltas[w] = difference(counts[w], vel.odom_base[w]);
      vel.odom_base[w] = counts[w];
    }
    int32_t twist[3];
    kin::forward(deltas, sampled - vel.odom_us, twist);
    vel.odom_us = sampled;
    reply_text(FS("ODOM,"));
    reply_int(twist[0]);
    reply_char(',');
    reply_int(twist[1]);
    reply_char(',');
    reply_int(twist[2]);
    reply_end();
  }
  if (state == STATE_TESTING && robot.mode.test.motor_test) {
    reply_text(FS("TEST,"));
    reply_wheel(robot.mode.test.wheel);
    reply_text(FS(",pwm:"));
    reply_int(robot.mode.test.pwm);
    reply_wheel_values(counts, false);
    reply_end();
  } else if (state != STATE_IDLE && state != STATE_ERROR) {
    reply_enc(counts, sampled);
  }
  if (!due(now, robot.slow_due_us)) return;
  robot.slow_due_us += IDLE_ENC_PERIOD_US;
  if (due(now, robot.slow_due_us)) robot.slow_due_us = now + IDLE_ENC_PERIOD_US; // fell behind
  if (state == STATE_IDLE || state == STATE_ERROR) {
    reply_enc(counts, sampled);
  } else if (state == STATE_MOVING) {
    reply_text(FS("Moving: remain="));
    reply_int(profile.remaining(robot.mode.move.progress));
    reply_end();
  }
}
