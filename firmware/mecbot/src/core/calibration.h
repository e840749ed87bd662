// CALIB as a non-blocking sequence advanced once per control tick:
// dead-zone scan (one motor at a time, FL, RL, RR, FR), three forward and three
// reverse sessions at CALIB_SESSION_PWM, then the record is saved.
#ifndef MECBOT_CORE_CALIBRATION_H
#define MECBOT_CORE_CALIBRATION_H

#include <stdint.h>
#include "../config.h"
#include "settings.h"

// Progress of one CALIB run. The caller owns the storage (robot.cpp keeps it
// in the memory the other modes use, since only one mode runs at a time).
struct CalibrationRun {
  uint8_t phase;
  uint8_t stage;
  uint8_t index; // dead zone: position in CALIB order; sessions: session number
  uint8_t ticks; // control periods spent in the current stage
  uint8_t pwm;   // dead-zone scan PWM
  int32_t base[4];
  uint16_t session[CALIB_SESSIONS][4];
  Calibration result;
};

void calib_start(CalibrationRun &run); // prints CALIB,start,phase:deadzone
// One control tick with the current encoder counts. Returns true once the
// sequence has finished: the new values are saved (CALIB,saved printed) and
// copied into `live`. The caller prints DONE. STOP simply stops calling it.
bool calib_tick(CalibrationRun &run, const int32_t counts[4], Calibration &live);

#endif
