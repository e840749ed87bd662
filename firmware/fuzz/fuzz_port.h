// Minimal host implementation of core/port.h for the libFuzzer target: a
// clock the fuzz input advances, a crude plant (encoder rate proportional to
// the PWM the chip last accepted, wheels that can be locked or turned by
// hand), I2C failure injection, an EEPROM image, and an output checker that
// sees every byte the firmware writes. No gtest code, no heap in the hot path.
#ifndef MECBOT_FUZZ_PORT_H
#define MECBOT_FUZZ_PORT_H

#include <stdint.h>

namespace fuzz {

enum I2cMode : uint8_t {
  I2C_HEALTHY,
  I2C_FAIL_ALL,   // every transfer NACKed (chip gone)
  I2C_FAIL_EVERY, // every n-th transfer fails (flaky bus)
};

const int kMaxLine = 80; // longest line we accept from the firmware

struct Port {
  uint32_t now_us;
  // Motors: what the core asked for last (even if the transfer failed) and
  // what the chip actually holds (only successful writes change it).
  int16_t requested_pwm[4];
  int16_t chip_pwm[4];
  uint32_t motor_writes;
  I2cMode i2c_mode;
  uint8_t i2c_every;
  // Plant: encoder position in ticks (sub-tick remainder kept), locks.
  int64_t position_mticks[4]; // milli-ticks
  int64_t zero_offset[4];     // ticks
  bool locked[4];
  uint8_t eeprom[1024];
  uint32_t heartbeats;
  // Output checking: the line being written, and a log of completed lines
  // since the last take (kept short: only the tail matters to the checks).
  char line[kMaxLine + 2];
  int line_length;
  bool pending_cr;
  uint32_t lines_total;
  // Bit set per line kind seen since the last clear_seen().
  uint32_t seen;
};

extern Port port;

enum LineKind : uint32_t {
  SEEN_DONE = 1u << 0,
  SEEN_OK = 1u << 1,
  SEEN_BUSY = 1u << 2,
  SEEN_UNKNOWN = 1u << 3,
  SEEN_OVERFLOW = 1u << 4,
  SEEN_WATCHDOG = 1u << 5,
  SEEN_MOVE_ACK = 1u << 6,
  SEEN_ENC = 1u << 7,
  SEEN_ERROR = 1u << 8, // any ERROR: line
  SEEN_OTHER = 1u << 9,
};

void reset(uint32_t start_us);
void step_plant(uint32_t dt_us);
void turn_by_hand(uint8_t wheel, int32_t ticks);
int32_t count(uint8_t wheel);
void clear_seen();
// Called on any broken output invariant: prints the reason and aborts, so
// libFuzzer records the input as a crash.
[[noreturn]] void violation(const char *what, const char *detail = "");

} // namespace fuzz

#endif
