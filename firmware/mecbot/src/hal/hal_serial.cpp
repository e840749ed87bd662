// UART output through the Arduino HardwareSerial (interrupt-driven, 64-byte
// TX ring: port_write_* block only while it is full). Input is read by the
// sketch's loop() with Serial.read() and handed to app_receive().
#include <Arduino.h>
#include <avr/pgmspace.h>

#include "../config.h"
#include "../core/port.h"
#include "hal_private.h"

void hal_serial_init() { Serial.begin(SERIAL_BAUD); }

void port_write_char(char c) { Serial.write(static_cast<uint8_t>(c)); }

void port_write_flash(const FlashStr *s) {
  const char *p = reinterpret_cast<const char *>(s);
  for (uint8_t c = pgm_read_byte(p); c != 0; c = pgm_read_byte(++p)) {
    Serial.write(c);
  }
}
