#include "calibration.h"
#include "../config.h"
#include "reply.h"
#include "robot.h"

namespace {

// Dead-zone scan: raise the PWM by one every kDzHoldTicks until the wheel has
// moved kDzMotionTicks; that PWM is its dead zone. Rest between motors.
const uint8_t kDzHoldTicks = 2;
const int32_t kDzMotionTicks = 4;
const uint8_t kDzRestTicks = 25;
// Speed sessions (in control periods): spin up, measure, rest (robot stops).
const uint8_t kSpinUpTicks = uint8_t(1000000UL / CONTROL_PERIOD_US);
// 3 s of measurement per session: with the dead-zone scan and the rests the
// whole calibration takes about 38 s (the reference: "~40 sec").
const uint8_t kMeasureTicks = uint8_t(3000000UL / CONTROL_PERIOD_US);
const uint8_t kRestTicks = uint8_t(1000000UL / CONTROL_PERIOD_US);

enum Phase : uint8_t { PHASE_DEADZONE, PHASE_FORWARD, PHASE_REVERSE };
enum Stage : uint8_t { STAGE_SCAN, STAGE_SPIN_UP, STAGE_MEASURE, STAGE_REST };

// CALIB order FL, RL, RR, FR as wheel indices.
uint8_t calib_wheel(uint8_t position) {
  return uint8_t(position == 0 ? WHEEL_FL : (position == 3 ? WHEEL_FR : position + 1));
}

// |a - b| without signed overflow, saturating at INT32_MAX.
int32_t distance(int32_t a, int32_t b) {
  const int32_t d = int32_t(uint32_t(a) - uint32_t(b));
  return d >= 0 ? d : (d < -0x7FFFFFFF ? 0x7FFFFFFF : -d);
}

uint16_t median3(uint16_t a, uint16_t b, uint16_t c) {
  if (a > b) { const uint16_t t = a; a = b; b = t; }
  if (b > c) b = c;
  return a > b ? a : b;
}


void begin_deadzone_motor(CalibrationRun &run, const int32_t counts[4]) {
  run.stage = STAGE_SCAN;
  run.ticks = 0;
  run.pwm = 0;
  run.base[calib_wheel(run.index)] = counts[calib_wheel(run.index)];
}

void begin_session(CalibrationRun &run) {
  run.stage = STAGE_SPIN_UP;
  run.ticks = 0;
}

void drive_all(int16_t pwm) {
  for (uint8_t w = 0; w < 4; ++w) robot_drive(w, pwm);
}

void deadzone_tick(CalibrationRun &run, const int32_t counts[4]) {
  const uint8_t wheel = calib_wheel(run.index);
  if (run.stage == STAGE_SCAN) {
    if (distance(counts[wheel], run.base[wheel]) >= kDzMotionTicks || run.pwm == 255) {
      robot_drive(wheel, 0);
      run.result.dead_zone[wheel] = run.pwm;
      reply_text(FS("CALIB,dz,"));
      reply_wheel(wheel);
      reply_char(':');
      reply_uint(run.pwm);
      reply_end();
      run.stage = STAGE_REST;
      run.ticks = 0;
      return;
    }
    if (++run.ticks >= kDzHoldTicks) {
      run.ticks = 0;
      ++run.pwm;
    }
    robot_drive(wheel, run.pwm);
    return;
  }
  if (++run.ticks < kDzRestTicks) return;
  if (++run.index < 4) {
    begin_deadzone_motor(run, counts);
    return;
  }
  reply_line(FS("CALIB,phase:forward"));
  run.phase = PHASE_FORWARD;
  run.index = 0;
  begin_session(run);
}

// Returns true when the whole calibration is complete.
bool session_tick(CalibrationRun &run, const int32_t counts[4], Calibration &live) {
  const bool forward = run.phase == PHASE_FORWARD;
  switch (run.stage) {
  case STAGE_SPIN_UP:
    drive_all(forward ? CALIB_SESSION_PWM : -CALIB_SESSION_PWM);
    if (++run.ticks >= kSpinUpTicks) {
      for (uint8_t w = 0; w < 4; ++w) run.base[w] = counts[w];
      run.stage = STAGE_MEASURE;
      run.ticks = 0;
    }
    return false;
  case STAGE_MEASURE: {
    if (++run.ticks < kMeasureTicks) {
      drive_all(forward ? CALIB_SESSION_PWM : -CALIB_SESSION_PWM);
      return false;
    }
    drive_all(0);
    uint16_t *values = run.session[run.index];
    for (uint8_t w = 0; w < 4; ++w) {
      // Mean ticks per period, rounded; reverse reported as a magnitude.
      const uint32_t rate =
          (uint32_t(distance(counts[w], run.base[w])) + kMeasureTicks / 2) / kMeasureTicks;
      values[w] = uint16_t(rate > 0xFFFF ? 0xFFFF : rate);
    }
    reply_text(forward ? FS("CALIB,fwd,") : FS("CALIB,rev,"));
    reply_uint(run.index + 1u);
    reply_char('/');
    reply_uint(CALIB_SESSIONS);
    int32_t wide[4];
    for (uint8_t w = 0; w < 4; ++w) wide[w] = values[w];
    reply_wheel_values(wide, true);
    reply_end();
    if (run.index + 1 < CALIB_SESSIONS) {
      ++run.index;
      run.stage = STAGE_REST;
      run.ticks = 0;
      return false;
    }
    // Last session of the phase: extrapolate the median to PWM 255.
    uint16_t *max_rate = forward ? run.result.max_fwd : run.result.max_rev;
    for (uint8_t w = 0; w < 4; ++w) {
      const uint32_t median = median3(run.session[0][w], run.session[1][w], run.session[2][w]);
      uint32_t scaled = (median * 255u + CALIB_SESSION_PWM / 2) / CALIB_SESSION_PWM;
      if (scaled > 0xFFFF) scaled = 0xFFFF;
      max_rate[w] = uint16_t(scaled == 0 ? 1 : scaled); // never 0: it divides the feed-forward
    }
    reply_calib_values(forward ? FS("CALIB,fwd,done") : FS("CALIB,rev,done"), max_rate);
    if (forward) {
      reply_line(FS("CALIB,phase:reverse"));
      run.phase = PHASE_REVERSE;
      run.index = 0;
      run.stage = STAGE_REST;
      run.ticks = 0;
      return false;
    }
    settings_save(run.result);
    live = run.result;
    reply_line(FS("CALIB,saved"));
    return true;
  }
  default: // STAGE_REST: motors braked, let the robot stop
    if (++run.ticks >= kRestTicks) begin_session(run);
    return false;
  }
}

} // namespace

void calib_start(CalibrationRun &run) {
  reply_line(FS("CALIB,start,phase:deadzone"));
  run.phase = PHASE_DEADZONE;
  run.stage = STAGE_REST;        // first tick takes the encoder baseline
  run.ticks = kDzRestTicks - 1u; // ... without actually resting
  run.index = 0xFF;              // incremented to 0 by that tick
}

bool calib_tick(CalibrationRun &run, const int32_t counts[4], Calibration &live) {
  if (run.phase == PHASE_DEADZONE) {
    deadzone_tick(run, counts);
    return false;
  }
  return session_tick(run, counts, live);
}
