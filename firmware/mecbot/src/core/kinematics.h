// Mecanum kinematics (X roller layout, REP-103 axes: x forward, y left, z up).
// Wheel order FL, FR, RL, RR; k = lx + ly (HALF_BASE_PLUS_TRACK_MM):
//   FL = vx - vy - k wz    FR = vx + vy + k wz
//   RL = vx + vy - k wz    RR = vx - vy + k wz
#ifndef MECBOT_CORE_KINEMATICS_H
#define MECBOT_CORE_KINEMATICS_H

#include <stdint.h>

namespace kin {

// Robot twist (mm/s, mm/s, mrad/s) -> wheel rates in ticks per control period.
void inverse(int16_t vx_mm_s, int16_t vy_mm_s, int16_t wz_mrad_s, float rates[4]);

// Scale all four rates by one factor so that no wheel exceeds its limit
// (max_fwd for positive rates, max_rev for negative), keeping the direction of
// motion. Returns the factor applied (1 when nothing saturates).
float saturate(float rates[4], const uint16_t max_fwd[4], const uint16_t max_rev[4]);

// Wheel tick deltas over dt_us -> robot twist (mm/s, mm/s, mrad/s), each
// rounded to the nearest integer (halves away from zero).
void forward(const int32_t deltas[4], uint32_t dt_us, int32_t twist[3]);

} // namespace kin

#endif
