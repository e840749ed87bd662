#include "app.h"
#include "../config.h"
#include "commands.h"
#include "line_parser.h"
#include "port.h"
#include "reply.h"
#include "robot.h"
#include "settings.h"

namespace {

LineParser parser;
uint32_t control_due_us;
uint32_t telemetry_due_us;


// Advances a periodic deadline; after a long stall it restarts from `now`
// instead of replaying every missed period.
void advance(uint32_t &deadline, uint32_t now, uint32_t period) {
  deadline += period;
  if (int32_t(now - deadline) >= 0) deadline = now + period;
}

} // namespace

void app_init() {
  parser = LineParser();
  Calibration &cal = robot_calibration();
  if (settings_load(cal) == SETTINGS_LOADED) {
    reply_calib_values(FS("CALIB,loaded,fwd"), cal.max_fwd);
    reply_calib_values(FS("CALIB,loaded,rev"), cal.max_rev);
    uint16_t dead_zone[4];
    for (uint8_t i = 0; i < 4; ++i) dead_zone[i] = cal.dead_zone[i];
    reply_calib_values(FS("CALIB,loaded,dz"), dead_zone);
  } else {
    reply_line(FS("CALIB,defaults"));
  }
  reply_line(FS("READY"));
  port_zero_encoders();
  reply_line(FS("ENC_RESET"));
  reply_line(FS("Robot initialized"));
  const uint32_t now = port_micros();
  robot_init(now);
  control_due_us = now + CONTROL_PERIOD_US;
  telemetry_due_us = now; // first (idle) ENC as soon as the loop runs
}

void app_receive(uint8_t byte) {
  const LineEvent event = parser.feed(byte);
  if (event == LINE_OVERFLOW) {
    reply_line(FS("ERROR: Buffer overflow"));
  } else if (event == LINE_READY) {
    Command command;
    if (command_parse(parser.text(), command)) robot_command(command, port_micros());
    else reply_line(FS("ERROR: Unknown"));
  }
}

void app_poll() {
  const uint32_t now = port_micros();
  if (int32_t(now - control_due_us) >= 0) {
    advance(control_due_us, now, CONTROL_PERIOD_US);
    port_heartbeat();
    robot_control_tick(now);
  }
  if (int32_t(now - telemetry_due_us) >= 0) {
    advance(telemetry_due_us, now, TELEMETRY_PERIOD_US);
    robot_telemetry_tick(now);
  }
}
