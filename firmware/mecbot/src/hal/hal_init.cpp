// Bring-up order matters for the simulator and for real pins:
// pull-ups first so the encoder lines have settled (the Wire/PCA9685 setup in
// between takes well over 500 us) before their state is sampled as "previous".
#include "hal.h"
#include "hal_private.h"

void hal_init() {
  hal_encoders_enable_pullups();
  hal_heartbeat_init();
  hal_serial_init();
  hal_motors_init();
  hal_encoders_start();
}
