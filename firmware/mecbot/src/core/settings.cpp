// Calibration record in EEPROM (layout in settings.h). Checked in the order
// blank, magic, version/length, CRC so the boot message can say what was wrong.
#include "settings.h"

#include "../config.h"
#include "port.h"

namespace {

const uint8_t kPayloadLength = 20;
const uint8_t kCrcOffset = 24;

static_assert(4 + kPayloadLength + 2 == SETTINGS_RECORD_SIZE, "record layout");

void put_u16(uint8_t *dst, uint16_t value) {
  dst[0] = uint8_t(value & 0xFF);
  dst[1] = uint8_t(value >> 8);
}

uint16_t get_u16(const uint8_t *src) { return uint16_t(src[0] | (uint16_t(src[1]) << 8)); }

void encode(const Calibration &cal, uint8_t record[SETTINGS_RECORD_SIZE]) {
  record[0] = SETTINGS_MAGIC0;
  record[1] = SETTINGS_MAGIC1;
  record[2] = SETTINGS_VERSION;
  record[3] = kPayloadLength;
  for (uint8_t i = 0; i < 4; ++i) {
    put_u16(&record[4 + 2 * i], cal.max_fwd[i]);
    put_u16(&record[12 + 2 * i], cal.max_rev[i]);
    record[20 + i] = cal.dead_zone[i];
  }
  put_u16(&record[kCrcOffset], crc16_ccitt(record, kCrcOffset));
}

bool all_bytes_equal(const uint8_t *data, uint8_t len, uint8_t value) {
  for (uint8_t i = 0; i < len; ++i) {
    if (data[i] != value) return false;
  }
  return true;
}

} // namespace

uint16_t crc16_ccitt(const uint8_t *data, uint16_t len, uint16_t crc) {
  while (len--) {
    crc ^= uint16_t(*data++) << 8;
    for (uint8_t bit = 0; bit < 8; ++bit) {
      crc = (crc & 0x8000) ? uint16_t((crc << 1) ^ 0x1021) : uint16_t(crc << 1);
    }
  }
  return crc;
}

void settings_defaults(Calibration &out) {
  for (uint8_t i = 0; i < 4; ++i) {
    out.max_fwd[i] = DEFAULT_MAX_RATE_FWD;
    out.max_rev[i] = DEFAULT_MAX_RATE_REV;
    out.dead_zone[i] = DEFAULT_DEAD_ZONE;
  }
}

SettingsStatus settings_load(Calibration &out) {
  settings_defaults(out);
  uint8_t record[SETTINGS_RECORD_SIZE];
  port_storage_read(SETTINGS_EEPROM_ADDR, record, SETTINGS_RECORD_SIZE);

  // Erased EEPROM reads 0xFF; an all-zero image (fresh simulator file) is
  // treated the same: nothing was ever written.
  if (all_bytes_equal(record, SETTINGS_RECORD_SIZE, 0xFF) ||
      all_bytes_equal(record, SETTINGS_RECORD_SIZE, 0x00)) {
    return SETTINGS_BLANK;
  }
  if (record[0] != SETTINGS_MAGIC0 || record[1] != SETTINGS_MAGIC1) return SETTINGS_BAD_MAGIC;
  if (record[2] != SETTINGS_VERSION || record[3] != kPayloadLength) return SETTINGS_OLD_VERSION;
  if (get_u16(&record[kCrcOffset]) != crc16_ccitt(record, kCrcOffset)) return SETTINGS_BAD_CRC;

  for (uint8_t i = 0; i < 4; ++i) {
    out.max_fwd[i] = get_u16(&record[4 + 2 * i]);
    out.max_rev[i] = get_u16(&record[12 + 2 * i]);
    out.dead_zone[i] = record[20 + i];
  }
  return SETTINGS_LOADED;
}

void settings_save(const Calibration &cal) {
  uint8_t record[SETTINGS_RECORD_SIZE];
  encode(cal, record);
  // Write only the bytes that differ: an EEPROM cell lasts ~100k writes.
  for (uint8_t i = 0; i < SETTINGS_RECORD_SIZE; ++i) {
    uint8_t stored;
    port_storage_read(SETTINGS_EEPROM_ADDR + i, &stored, 1);
    if (stored != record[i]) port_storage_write(SETTINGS_EEPROM_ADDR + i, &record[i], 1);
  }
}
