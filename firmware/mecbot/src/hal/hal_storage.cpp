// EEPROM through avr-libc. eeprom_update_byte skips bytes that already hold
// the value: fewer erase/write cycles, and an unchanged record costs no
// 3.4 ms-per-byte write time.
#include <avr/eeprom.h>

#include "../core/port.h"

void port_storage_read(uint16_t addr, uint8_t *dst, uint16_t len) {
  eeprom_read_block(dst, reinterpret_cast<const void *>(addr), len);
}

void port_storage_write(uint16_t addr, const uint8_t *src, uint16_t len) {
  for (uint16_t i = 0; i < len; ++i) {
    eeprom_update_byte(reinterpret_cast<uint8_t *>(addr + i), src[i]);
  }
}
