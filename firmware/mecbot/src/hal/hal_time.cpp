// Time base and heartbeat.
#include <Arduino.h>
#include <avr/io.h>

#include "../config.h"
#include "../core/port.h"
#include "hal_private.h"

static_assert(HEARTBEAT_PORT == 'B' && HEARTBEAT_BIT == 5,
              "hal_time.cpp drives the heartbeat on PB5 (D13)");

// Timer0 overflow count kept by the Arduino core: 4 us resolution at 16 MHz.
uint32_t port_micros() { return micros(); }

void hal_heartbeat_init() {
  PORTB &= ~_BV(PB5); // start low
  DDRB |= _BV(PB5);
}

// Writing 1 to a PINx bit toggles that PORTx bit in one SBI instruction:
// no read-modify-write of PORTB, so the RL encoder pull-ups (PB0, PB1) and
// interrupts are never disturbed.
void port_heartbeat() { PINB = _BV(PB5); }
