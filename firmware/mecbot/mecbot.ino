// mecbot firmware sketch: wiring only. The application lives in src/core
// (hardware-free), the ATmega328P layer in src/hal.
#include "src/core/app.h"
#include "src/hal/hal.h"

void setup() {
  hal_init();
  app_init();
}

void loop() {
  // Drain what has arrived: handling a byte takes microseconds, far less than
  // the 87 us a byte takes to arrive at 115200 baud, so this always ends.
  for (int c = Serial.read(); c >= 0; c = Serial.read()) {
    app_receive(static_cast<uint8_t>(c));
  }
  app_poll();
}
