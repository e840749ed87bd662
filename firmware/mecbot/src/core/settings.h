// Calibration settings and their versioned EEPROM record.
// Record layout at SETTINGS_EEPROM_ADDR (26 bytes, little-endian):
//   0  'M' 'B'         magic
//   2  version (2)     SETTINGS_VERSION
//   3  payload length  (20)
//   4  max_fwd[4]      uint16, ticks/period at PWM 255, order FL FR RL RR
//   12 max_rev[4]      uint16, magnitudes
//   20 dead_zone[4]    uint8, PWM
//   24 crc             CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) of bytes 0..23
#ifndef MECBOT_CORE_SETTINGS_H
#define MECBOT_CORE_SETTINGS_H

#include <stdint.h>

struct Calibration {
  uint16_t max_fwd[4];
  uint16_t max_rev[4];
  uint8_t dead_zone[4];
};

enum SettingsStatus : uint8_t {
  SETTINGS_LOADED,
  SETTINGS_BLANK,       // erased EEPROM (all 0xFF) or never written
  SETTINGS_BAD_MAGIC,
  SETTINGS_OLD_VERSION, // magic ok, different version or length
  SETTINGS_BAD_CRC,
};

#define SETTINGS_RECORD_SIZE 26

uint16_t crc16_ccitt(const uint8_t *data, uint16_t len, uint16_t crc = 0xFFFF);
void settings_defaults(Calibration &out);
// Reads the record through port_storage_read. Anything but SETTINGS_LOADED
// leaves `out` holding the compiled defaults.
SettingsStatus settings_load(Calibration &out);
void settings_save(const Calibration &cal);

#endif
