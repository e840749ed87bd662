// Command syntax: one line of text -> one Command, or "not a command".
// Syntax only; whether the robot may do it now is robot.cpp's business (a
// malformed line is ERROR: Unknown in every state, before any BUSY check).
#ifndef MECBOT_CORE_COMMANDS_H
#define MECBOT_CORE_COMMANDS_H

#include <stdint.h>

// Move kinds double as the direction numbers printed in "MOVE cmd: dir=D".
enum CommandKind : uint8_t {
  CMD_FWD = 1,
  CMD_BWD,
  CMD_LEFT,
  CMD_RIGHT,
  CMD_TURN,
  CMD_DIAGFL,
  CMD_DIAGFR,
  CMD_DIAGBL,
  CMD_DIAGBR,
  CMD_STOP,
  CMD_READ,
  CMD_VEL,
  CMD_CALIB,
  CMD_TMOTOR,
  CMD_TENC,
};

inline bool command_is_move(uint8_t kind) { return kind >= CMD_FWD && kind <= CMD_DIAGBR; }

struct Command {
  uint8_t kind;
  // Moves: speed (clamped 20..255), ticks (non-zero; negative only for TURN).
  // VEL: vx, vy, wz clamped to the protocol limits.
  // TMOTOR: wheel index 0..3, pwm clamped to -255..255.
  int32_t arg[3];
};

// Returns false for anything that is not exactly a valid command.
bool command_parse(const char *line, Command &out);

// Wheel signs of a move direction, index order FL, FR, RL, RR: +1, -1 or 0.
int8_t direction_sign(uint8_t direction, uint8_t wheel);

// Decimal integer with optional sign over [begin, end); must fit int32.
bool parse_int32(const char *begin, const char *end, int32_t &out);

#endif
