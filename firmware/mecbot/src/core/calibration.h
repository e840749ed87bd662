// CALIB as a non-blocking sequence advanced once per control tick:
// dead-zone scan (one motor at a time, FL, RL, RR, FR), three forward and three
// reverse sessions at CALIB_SESSION_PWM, then the record is saved.
#ifndef MECBOT_CORE_CALIBRATION_H
#define MECBOT_CORE_CALIBRATION_H

#include <stdint.h>
#include "settings.h"

void calib_start(); // prints CALIB,start,phase:deadzone
// One control tick with the current encoder counts. Returns true once the
// sequence has finished: the new values are saved (CALIB,saved printed) and
// copied into `live`. The caller prints DONE.
bool calib_tick(const int32_t counts[4], Calibration &live);

#endif
