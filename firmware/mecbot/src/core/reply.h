// Reply writer: every byte goes out through port_write_char/port_write_flash.
// Numbers are formatted here (no printf: it costs ~1.5 KB of flash on AVR).
#ifndef MECBOT_CORE_REPLY_H
#define MECBOT_CORE_REPLY_H

#include <stdint.h>
#include "flash.h"

void reply_text(const FlashStr *text);  // no line end
void reply_line(const FlashStr *text);  // text + "\r\n"
void reply_end();                       // "\r\n"
void reply_char(char c);
void reply_int(int32_t value);
void reply_uint(uint32_t value);
void reply_wheel(uint8_t wheel);        // "FL", "FR", "RL", "RR"

// ",FL:n,FR:n,RL:n,RR:n" (wire order of ENC/TEST) or, with calib_order,
// ",FL:n,RL:n,RR:n,FR:n" (the order the CALIB lines use).
void reply_wheel_values(const int32_t values[4], bool calib_order);

// "<label>,FL:n,RL:n,RR:n,FR:n\r\n": the CALIB lines carrying per-wheel values.
void reply_calib_values(const FlashStr *label, const uint16_t values[4]);

// "ENC,FL:n,FR:n,RL:n,RR:n,t_us:n\r\n"
void reply_enc(const int32_t counts[4], uint32_t t_us);

#endif
