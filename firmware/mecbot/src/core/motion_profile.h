// Speed profile of a position move: accelerate to the cruise rate given by the
// speed byte, then follow a deceleration curve on the remaining distance so the
// robot arrives at the target slowly and stops without overshoot.
// Rates are in encoder ticks per control period, always >= 0; the caller
// applies each driven wheel's direction.
#ifndef MECBOT_CORE_MOTION_PROFILE_H
#define MECBOT_CORE_MOTION_PROFILE_H

#include <stdint.h>

class MoveProfile {
public:
  // speed: 20..255 (already clamped); target: |ticks| > 0; top_rate: the
  // slowest driven wheel's max rate (ticks/period at PWM 255); initial_rate:
  // how fast the driven wheels already turn in the move's direction (a move
  // preempting another continues from there instead of ramping from zero).
  void start(uint8_t speed, int32_t target, float top_rate, float initial_rate = 0);
  // progress: mean |ticks| of the driven wheels since the move started.
  // Returns the rate to command for the next period; 0 once done().
  float rate(int32_t progress);
  bool done(int32_t progress) const { return progress >= target_ - stop_margin_; }
  int32_t remaining(int32_t progress) const { return target_ - progress; }

private:
  int32_t target_ = 0;
  int32_t stop_margin_ = 0; // ticks before the target at which braking starts
  float cruise_ = 0;
  float current_ = 0;
  float accel_ = 0; // rate change per period (up and down)
  float crawl_ = 0; // slowest rate commanded before the brake point
};

#endif
