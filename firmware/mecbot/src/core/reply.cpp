#include "reply.h"
#include "port.h"

void reply_text(const FlashStr *text) { port_write_flash(text); }

void reply_end() {
  port_write_char('\r');
  port_write_char('\n');
}

void reply_line(const FlashStr *text) {
  port_write_flash(text);
  reply_end();
}

void reply_char(char c) { port_write_char(c); }

void reply_uint(uint32_t value) {
  char digits[10]; // 4294967295 has 10 digits
  uint8_t n = 0;
  do {
    digits[n++] = char('0' + value % 10u);
    value /= 10u;
  } while (value != 0);
  while (n != 0) port_write_char(digits[--n]);
}

void reply_int(int32_t value) {
  if (value < 0) {
    port_write_char('-');
    // Negate in unsigned arithmetic so INT32_MIN works too.
    reply_uint(0u - uint32_t(value));
  } else {
    reply_uint(uint32_t(value));
  }
}

void reply_wheel(uint8_t wheel) {
  // Index order FL, FR, RL, RR: bit 1 selects front/rear, bit 0 left/right.
  // Computed rather than looked up so no table lands in RAM on AVR.
  port_write_char((wheel & 2u) ? 'R' : 'F');
  port_write_char((wheel & 1u) ? 'R' : 'L');
}

void reply_wheel_values(const int32_t values[4], bool calib_order) {
  for (uint8_t i = 0; i < 4; ++i) {
    // CALIB order FL, RL, RR, FR is index order 0, 2, 3, 1.
    const uint8_t wheel = calib_order ? uint8_t(i == 0 ? 0 : (i == 3 ? 1 : i + 1)) : i;
    port_write_char(',');
    reply_wheel(wheel);
    port_write_char(':');
    reply_int(values[wheel]);
  }
}

void reply_enc(const int32_t counts[4], uint32_t t_us) {
  reply_text(FS("ENC"));
  reply_wheel_values(counts, false);
  reply_text(FS(",t_us:"));
  reply_uint(t_us);
  reply_end();
}

void reply_calib_values(const FlashStr *label, const uint16_t values[4]) {
  int32_t wide[4];
  for (uint8_t i = 0; i < 4; ++i) wide[i] = values[i];
  reply_text(label);
  reply_wheel_values(wide, true);
  reply_end();
}
