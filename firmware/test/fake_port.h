// Host implementation of core/port.h for the tests: captured output lines, a
// settable clock, fake EEPROM, motor PWM record, I2C failure injection and a
// simulated plant (each wheel a DC motor with dead zone, first-order lag and
// a maximum speed) that turns PWM into encoder counts as time advances.
#ifndef MECBOT_TEST_FAKE_PORT_H
#define MECBOT_TEST_FAKE_PORT_H

#include <stdint.h>
#include <string>
#include <vector>

namespace fake {

struct Motor {
  float dead_zone = 40;   // PWM at or below which the wheel does not turn
  float max_fwd = 150;    // ticks per 20 ms period at PWM +255
  float max_rev = 150;    // ticks per 20 ms period at PWM -255 (magnitude)
  float tau_s = 0.05f;    // time constant of the speed response
  bool locked = false;    // stalled wheel: never turns
};

struct State {
  uint32_t now_us = 0;
  std::string partial;              // output since the last line end
  std::vector<std::string> lines;   // complete lines, without "\r\n"
  std::vector<uint32_t> line_times; // port_micros() when each line ended
  int bare_newlines = 0;            // lines ended by "\n" without "\r"
  uint8_t eeprom[1024];
  int eeprom_writes = 0;            // port_storage_write calls
  int16_t pwm[4] = {0, 0, 0, 0};    // last PWM written per wheel
  int motor_writes = 0;
  int fail_next_writes = 0;         // the next N port_set_motor calls fail
  bool fail_all_writes = false;
  uint32_t motor_write_us = 0;      // time one port_set_motor takes (a real I2C
                                    // transfer: ~300 us at 400 kHz); plant moves on
  int heartbeats = 0;
  Motor motor[4];
  double position[4] = {0, 0, 0, 0}; // ticks, absolute
  double speed[4] = {0, 0, 0, 0};    // ticks per second
  int64_t zero_offset[4] = {0, 0, 0, 0};
};

extern State state;

void reset(uint32_t start_us = 1000); // everything back to defaults, EEPROM blank
std::vector<std::string> take_lines();  // lines so far, then clears them
int32_t count(int wheel);               // encoder value the firmware sees
void add_ticks(int wheel, int32_t ticks); // turn a wheel by hand
void step_plant(uint32_t dt_us);        // advance physics only
// Advance time by `us` in `step_us` increments: plant, clock, app_poll().
void run_us(uint64_t us, uint32_t step_us = 500);
inline void run_ms(uint32_t ms) { run_us(uint64_t(ms) * 1000u); }
// Feed a string to app_receive byte by byte.
void send(const std::string &text);
bool wheels_at_rest();

} // namespace fake

#endif
