// Mecanum kinematics: known numbers, sign conventions, round trips,
// saturation and rounding.
#include <gtest/gtest.h>
#include <cmath>

#include "config.h"
#include "core/kinematics.h"

namespace {

const float kTicksPerMm = float(TICKS_PER_MM_NUM) / float(TICKS_PER_MM_DEN);
const float kPeriodS = float(CONTROL_PERIOD_US) / 1e6f;

// Wheel rates (ticks/period) held for dt_us -> integer tick deltas.
void deltas_from_rates(const float rates[4], uint32_t dt_us, int32_t deltas[4]) {
  const float periods = float(dt_us) / float(CONTROL_PERIOD_US);
  for (int i = 0; i < 4; ++i) deltas[i] = int32_t(std::lround(rates[i] * periods));
}

void expect_rates(int16_t vx, int16_t vy, int16_t wz, float fl, float fr, float rl, float rr) {
  float r[4];
  kin::inverse(vx, vy, wz, r);
  const float s = kTicksPerMm * kPeriodS;
  EXPECT_NEAR(r[0], fl * s, 1e-3f) << vx << "," << vy << "," << wz;
  EXPECT_NEAR(r[1], fr * s, 1e-3f) << vx << "," << vy << "," << wz;
  EXPECT_NEAR(r[2], rl * s, 1e-3f) << vx << "," << vy << "," << wz;
  EXPECT_NEAR(r[3], rr * s, 1e-3f) << vx << "," << vy << "," << wz;
}

} // namespace

TEST(Kinematics, KnownNumbers) {
  float r[4];
  kin::inverse(436, 0, 0, r);
  for (int i = 0; i < 4; ++i) EXPECT_NEAR(r[i], 149.9f, 0.05f);
  EXPECT_NEAR(r[0], 436 * 17.1887f * 0.02f, 1e-3f);

  const int32_t d[4] = {150, 150, 150, 150}; // one control period
  int32_t t[3];
  kin::forward(d, CONTROL_PERIOD_US, t);
  EXPECT_EQ(t[0], 436);
  EXPECT_EQ(t[1], 0);
  EXPECT_EQ(t[2], 0);
}

TEST(Kinematics, SignConventions) {
  // Forward: all wheels forward.
  expect_rates(100, 0, 0, 100, 100, 100, 100);
  // vy > 0 is left: FL and RR backwards, FR and RL forwards.
  expect_rates(0, 100, 0, -100, 100, 100, -100);
  // wz > 0 is CCW: left wheels backwards, right wheels forwards. 1000 mrad/s
  // at k = 200 mm is 200 mm/s at the wheel.
  expect_rates(0, 0, 1000, -200, 200, -200, 200);
  // Combined motion is the sum.
  expect_rates(100, 50, 500, 100 - 50 - 100, 100 + 50 + 100, 100 + 50 - 100, 100 - 50 + 100);
}

TEST(Kinematics, ProtocolWheelPatterns) {
  // Team choice 2: LEFT = -++-, TURN(+) = -+-+ in FL,FR,RL,RR.
  float r[4];
  kin::inverse(0, 300, 0, r);
  EXPECT_LT(r[0], 0);
  EXPECT_GT(r[1], 0);
  EXPECT_GT(r[2], 0);
  EXPECT_LT(r[3], 0);
  kin::inverse(0, 0, 1500, r);
  EXPECT_LT(r[0], 0);
  EXPECT_GT(r[1], 0);
  EXPECT_LT(r[2], 0);
  EXPECT_GT(r[3], 0);
  // Diagonal forward-left drives only FR and RL.
  kin::inverse(200, 200, 0, r);
  EXPECT_FLOAT_EQ(r[0], 0);
  EXPECT_GT(r[1], 0);
  EXPECT_GT(r[2], 0);
  EXPECT_FLOAT_EQ(r[3], 0);
}

TEST(Kinematics, RoundTripsPureAndCombined) {
  struct Twist { int16_t vx, vy, wz; };
  const Twist cases[] = {
    {436, 0, 0}, {-250, 0, 0}, {0, 300, 0}, {0, -500, 0}, {0, 0, 1000}, {0, 0, -2500},
    {200, 200, 0}, {300, -120, 700}, {-500, 500, -2500}, {1, -1, 3}, {0, 0, 0},
  };
  for (const Twist &c : cases) {
    float r[4];
    kin::inverse(c.vx, c.vy, c.wz, r);
    // Hold for one second (50 periods) so the tick quantisation stays small.
    int32_t d[4];
    deltas_from_rates(r, 1000000UL, d);
    int32_t t[3];
    kin::forward(d, 1000000UL, t);
    EXPECT_NEAR(t[0], c.vx, 1) << c.vx << "," << c.vy << "," << c.wz;
    EXPECT_NEAR(t[1], c.vy, 1) << c.vx << "," << c.vy << "," << c.wz;
    EXPECT_NEAR(t[2], c.wz, 3) << c.vx << "," << c.vy << "," << c.wz; // 1 tick ~ 3 mrad/s here
  }
}

TEST(Kinematics, ForwardFromRawDeltas) {
  // 50 ms (ODOM period) of pure rotation, 100 ticks per wheel.
  const int32_t d[4] = {-100, 100, -100, 100};
  int32_t t[3];
  kin::forward(d, TELEMETRY_PERIOD_US, t);
  EXPECT_EQ(t[0], 0);
  EXPECT_EQ(t[1], 0);
  // 100 ticks / 17.1887 / 0.05 s = 116.355 mm/s; / 0.2 m = 581.78 mrad/s
  EXPECT_EQ(t[2], 582);
  kin::forward(d, 0, t); // no time elapsed: no division by zero
  EXPECT_EQ(t[0], 0);
  EXPECT_EQ(t[2], 0);
}

TEST(Kinematics, ForwardRoundsHalvesAwayFromZero) {
  // Over 1 s, a tick sum S/4 gives S/4 / 17.1887 mm/s.
  int32_t t[3];
  // 43 ticks: 2.5016 mm/s -> 3 (truncation would give 2)
  const int32_t up[4] = {43, 43, 43, 43};
  kin::forward(up, 1000000UL, t);
  EXPECT_EQ(t[0], 3);
  const int32_t down[4] = {-43, -43, -43, -43};
  kin::forward(down, 1000000UL, t);
  EXPECT_EQ(t[0], -3);
  // 42 ticks: 2.4435 mm/s -> 2, and -2 for the mirror
  const int32_t below[4] = {42, 42, 42, 42};
  kin::forward(below, 1000000UL, t);
  EXPECT_EQ(t[0], 2);
  const int32_t below_neg[4] = {-42, -42, -42, -42};
  kin::forward(below_neg, 1000000UL, t);
  EXPECT_EQ(t[0], -2);
  // Sideways: 30 ticks in 50 ms = 34.905 mm/s -> 35 (not 34)
  const int32_t side[4] = {-30, 30, 30, -30};
  kin::forward(side, TELEMETRY_PERIOD_US, t);
  EXPECT_EQ(t[1], 35);
  const int32_t side_neg[4] = {30, -30, -30, 30};
  kin::forward(side_neg, TELEMETRY_PERIOD_US, t);
  EXPECT_EQ(t[1], -35);
}

TEST(Kinematics, SaturateKeepsRatios) {
  const uint16_t fwd[4] = {150, 140, 150, 150};
  const uint16_t rev[4] = {120, 150, 150, 150};
  float r[4];
  kin::inverse(500, 300, 1500, r); // far beyond the limits
  float before[4];
  for (int i = 0; i < 4; ++i) before[i] = r[i];
  const float factor = kin::saturate(r, fwd, rev);
  ASSERT_GT(factor, 0.0f);
  ASSERT_LT(factor, 1.0f);
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(r[i], before[i] * factor, 1e-4f);
    const float limit = r[i] > 0 ? fwd[i] : rev[i];
    EXPECT_LE(std::fabs(r[i]), limit + 1e-3f);
  }
  // The wheel that set the factor sits exactly at its limit: FR forward at 140.
  EXPECT_NEAR(r[1], 140.0f, 1e-3f);
  // Ratio between components kept: FL/FR unchanged.
  EXPECT_NEAR(r[0] / r[1], before[0] / before[1], 1e-5f);
}

TEST(Kinematics, SaturateUsesTheLimitOfEachDirection) {
  const uint16_t fwd[4] = {200, 200, 200, 200};
  const uint16_t rev[4] = {100, 100, 100, 100};
  float r[4] = {-150, 150, 150, -150}; // reverse wheels exceed 100
  EXPECT_NEAR(kin::saturate(r, fwd, rev), 100.0f / 150.0f, 1e-6f);
  EXPECT_NEAR(r[0], -100.0f, 1e-4f);
  EXPECT_NEAR(r[1], 100.0f, 1e-4f);
  float f[4] = {150, -50, 150, -50}; // forward within 200, reverse within 100
  EXPECT_FLOAT_EQ(kin::saturate(f, fwd, rev), 1.0f);
  EXPECT_FLOAT_EQ(f[0], 150.0f);
  EXPECT_FLOAT_EQ(f[1], -50.0f);
}

TEST(Kinematics, SaturateNeverScalesUp) {
  const uint16_t lim[4] = {150, 150, 150, 150};
  float r[4] = {10, -20, 30, 0};
  EXPECT_FLOAT_EQ(kin::saturate(r, lim, lim), 1.0f);
  EXPECT_FLOAT_EQ(r[0], 10.0f);
  EXPECT_FLOAT_EQ(r[1], -20.0f);
  EXPECT_FLOAT_EQ(r[2], 30.0f);
  EXPECT_FLOAT_EQ(r[3], 0.0f);
  float z[4] = {0, 0, 0, 0};
  EXPECT_FLOAT_EQ(kin::saturate(z, lim, lim), 1.0f);
}

TEST(Kinematics, SaturateWithAZeroLimitStopsEverything) {
  const uint16_t fwd[4] = {150, 0, 150, 150};
  const uint16_t rev[4] = {150, 150, 150, 150};
  float r[4] = {50, 50, 50, 50};
  EXPECT_FLOAT_EQ(kin::saturate(r, fwd, rev), 0.0f);
  for (int i = 0; i < 4; ++i) EXPECT_FLOAT_EQ(r[i], 0.0f);
}
