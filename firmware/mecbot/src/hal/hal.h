// The ATmega328P chip layer: implements core/port.h on the Arduino core.
// hal_init() must run once, before app_init(), with interrupts enabled
// (Arduino's init() has done that before setup()).
#ifndef MECBOT_HAL_HAL_H
#define MECBOT_HAL_HAL_H

void hal_init();

#endif
