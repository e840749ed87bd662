// The firmware application: protocol, state machine and control, hardware-free.
// The sketch wires Arduino's setup()/loop() to these three calls.
#ifndef MECBOT_CORE_APP_H
#define MECBOT_CORE_APP_H

#include <stdint.h>

void app_init();               // load settings, print the boot banner
void app_receive(uint8_t byte); // one byte from the host, in arrival order
void app_poll();               // call as often as possible: runs due ticks

#endif
