// Mecanum kinematics (formulas in kinematics.h). Float throughout: on AVR
// float and double are both 32 bit, on the host we stay in float on purpose
// so both builds compute the same numbers.
#include "kinematics.h"

#include "../config.h"

namespace kin {

namespace {

// (ticks per control period) per (mm/s) = ticks/mm * period in s.
const float kTicksPerPeriodPerMmS = float(TICKS_PER_MM_NUM) / float(TICKS_PER_MM_DEN) *
                                    (float(CONTROL_PERIOD_US) / 1000000.0f);
const float kHalfBasePlusTrackMm = float(HALF_BASE_PLUS_TRACK_MM);

float absf(float v) { return v < 0 ? -v : v; }

int32_t round_half_away(float v) {
  return v < 0 ? -int32_t(-v + 0.5f) : int32_t(v + 0.5f);
}

} // namespace

void inverse(int16_t vx_mm_s, int16_t vy_mm_s, int16_t wz_mrad_s, float rates[4]) {
  const float vx = float(vx_mm_s);
  const float vy = float(vy_mm_s);
  const float rot = kHalfBasePlusTrackMm * float(wz_mrad_s) / 1000.0f; // mm/s at the wheel
  rates[0] = (vx - vy - rot) * kTicksPerPeriodPerMmS; // FL
  rates[1] = (vx + vy + rot) * kTicksPerPeriodPerMmS; // FR
  rates[2] = (vx + vy - rot) * kTicksPerPeriodPerMmS; // RL
  rates[3] = (vx - vy + rot) * kTicksPerPeriodPerMmS; // RR
}

float saturate(float rates[4], const uint16_t max_fwd[4], const uint16_t max_rev[4]) {
  float factor = 1.0f;
  for (uint8_t i = 0; i < 4; ++i) {
    const float magnitude = absf(rates[i]);
    const float limit = float(rates[i] > 0 ? max_fwd[i] : max_rev[i]);
    if (magnitude > limit) {
      const float wheel_factor = limit / magnitude;
      if (wheel_factor < factor) factor = wheel_factor;
    }
  }
  if (factor < 1.0f) {
    for (uint8_t i = 0; i < 4; ++i) rates[i] *= factor;
  }
  return factor;
}

void forward(const int32_t deltas[4], uint32_t dt_us, int32_t twist[3]) {
  if (dt_us == 0) {
    twist[0] = twist[1] = twist[2] = 0;
    return;
  }
  // Sums in integers (exact), one float scale at the end.
  const int32_t sum_x = deltas[0] + deltas[1] + deltas[2] + deltas[3];
  const int32_t sum_y = -deltas[0] + deltas[1] + deltas[2] - deltas[3];
  const int32_t sum_w = -deltas[0] + deltas[1] - deltas[2] + deltas[3];
  // mm/s per (tick sum / 4) over dt: 1 / (ticks/mm * dt in s)
  const float mm_s_per_tick_sum = float(TICKS_PER_MM_DEN) * 1000000.0f /
                                  (4.0f * float(TICKS_PER_MM_NUM) * float(dt_us));
  twist[0] = round_half_away(float(sum_x) * mm_s_per_tick_sum);
  twist[1] = round_half_away(float(sum_y) * mm_s_per_tick_sum);
  twist[2] = round_half_away(float(sum_w) * mm_s_per_tick_sum * 1000.0f / kHalfBasePlusTrackMm);
}

} // namespace kin
