// Position moves against the simulated plant: stopping accuracy, reply order,
// telemetry rates, stall and timeout.
#include <cstdio>
#include <cstdlib>

#include "test_helpers.h"

namespace {

class Moves : public Booted {
protected:
  // Runs until DONE or an ERROR (or `limit_ms`), then until the wheels rest.
  Lines run_move(uint32_t limit_ms = 40000) {
    Lines all;
    for (uint32_t t = 0; t < limit_ms; t += 20) {
      Lines got = run(20);
      all.insert(all.end(), got.begin(), got.end());
      if (!got.empty() && (got.back() == "DONE" || starts_with(got.back(), "ERROR"))) break;
    }
    for (int i = 0; i < 100 && !fake::wheels_at_rest(); ++i) fake::run_ms(10);
    fake::take_lines();
    return all;
  }
  // Mean |count| of the wheels the direction drives, once at rest.
  int32_t progress(const std::vector<int> &wheels) {
    int64_t sum = 0;
    for (int w : wheels) sum += std::abs(fake::count(w));
    return int32_t(sum / int64_t(wheels.size()));
  }
};

struct Accuracy {
  int speed;
  int32_t ticks;
};

class StoppingAccuracy : public Moves, public ::testing::WithParamInterface<Accuracy> {};

TEST_P(StoppingAccuracy, ForwardStopsWithin34TicksOfTarget) {
  const Accuracy p = GetParam();
  Lines got = reply("FWD," + std::to_string(p.speed) + "," + std::to_string(p.ticks) + "\n");
  ASSERT_EQ(got.back(), "OK");
  Lines log = run_move();
  ASSERT_FALSE(log.empty());
  EXPECT_EQ(log.back(), "DONE");
  const int32_t at_rest = progress({0, 1, 2, 3});
  std::printf("    FWD speed %d target %d: rest at %d (error %+d ticks)\n", p.speed, p.ticks,
              at_rest, at_rest - p.ticks);
  EXPECT_LE(std::abs(at_rest - p.ticks), 34);
}

INSTANTIATE_TEST_SUITE_P(Speeds, StoppingAccuracy,
                         ::testing::Values(Accuracy{100, 1719}, Accuracy{150, 1719},
                                           Accuracy{100, 8595}, Accuracy{150, 8595},
                                           Accuracy{150, 300}, Accuracy{20, 500},
                                           Accuracy{60, 17190}));

} // namespace
