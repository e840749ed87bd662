#include "commands.h"
#include "../config.h"

namespace {

// Command names are packed into an integer, base 27 ('A'..'Z' -> 1..26), so
// the command table is a switch on constants in flash instead of a string
// table in RAM. The packing is exact (no hash collisions) up to 6 letters.
const uint8_t kMaxNameLength = 6;

constexpr uint32_t name_code(const char *name, uint32_t code = 0) {
  return *name ? name_code(name + 1, code * 27u + uint32_t(*name - 'A' + 1)) : code;
}

// Code of the name in [begin, end), or 0 when it cannot be a command name.
uint32_t code_of(const char *begin, const char *end) {
  if (end - begin > kMaxNameLength) return 0;
  uint32_t code = 0;
  for (const char *p = begin; p != end; ++p) {
    if (*p < 'A' || *p > 'Z') return 0;
    code = code * 27u + uint32_t(*p - 'A' + 1);
  }
  return code;
}

uint8_t kind_of(uint32_t code) {
  switch (code) {
  case name_code("FWD"): return CMD_FWD;
  case name_code("BWD"): return CMD_BWD;
  case name_code("LEFT"): return CMD_LEFT;
  case name_code("RIGHT"): return CMD_RIGHT;
  case name_code("TURN"): return CMD_TURN;
  case name_code("DIAGFL"): return CMD_DIAGFL;
  case name_code("DIAGFR"): return CMD_DIAGFR;
  case name_code("DIAGBL"): return CMD_DIAGBL;
  case name_code("DIAGBR"): return CMD_DIAGBR;
  case name_code("STOP"): return CMD_STOP;
  case name_code("READ"): return CMD_READ;
  case name_code("VEL"): return CMD_VEL;
  case name_code("CALIB"): return CMD_CALIB;
  case name_code("TMOTOR"): return CMD_TMOTOR;
  case name_code("TENC"): return CMD_TENC;
  default: return 0;
  }
}

// Parameters after the name, each between commas (or the line end).
const uint8_t kMaxParams = 3;

// Wheel signs per direction packed two bits per wheel (FL in bits 0-1):
// 01 = +1, 11 = -1, 00 = 0. One byte per direction.
uint8_t sign_bits(uint8_t direction) {
  switch (direction) {
  case CMD_FWD: return 0x55;    // + + + +
  case CMD_BWD: return 0xFF;    // - - - -
  case CMD_LEFT: return 0xD7;   // - + + -   (FL-, FR+, RL+, RR-)
  case CMD_RIGHT: return 0x7D;  // + - - +
  case CMD_TURN: return 0x77;   // - + - +   (CCW)
  case CMD_DIAGFL: return 0x14; // 0 + + 0
  case CMD_DIAGFR: return 0x41; // + 0 0 +
  case CMD_DIAGBL: return 0xC3; // - 0 0 -
  case CMD_DIAGBR: return 0x3C; // 0 - - 0
  default: return 0;
  }
}

int32_t clamp32(int32_t v, int32_t lo, int32_t hi) { return v < lo ? lo : (v > hi ? hi : v); }

bool parse_wheel(const char *begin, const char *end, int32_t &wheel) {
  if (end - begin == 2 && (begin[0] == 'F' || begin[0] == 'R') &&
      (begin[1] == 'L' || begin[1] == 'R')) {
    wheel = (begin[0] == 'R' ? 2 : 0) + (begin[1] == 'R' ? 1 : 0);
    return true;
  }
  return parse_int32(begin, end, wheel) && wheel >= 0 && wheel <= 3;
}

} // namespace

int8_t direction_sign(uint8_t direction, uint8_t wheel) {
  const uint8_t bits = uint8_t(sign_bits(direction) >> (2 * wheel)) & 3u;
  return bits == 0 ? 0 : (bits == 1 ? 1 : -1);
}

bool parse_int32(const char *begin, const char *end, int32_t &out) {
  const char *p = begin;
  bool negative = false;
  if (p != end && (*p == '+' || *p == '-')) negative = *p++ == '-';
  if (p == end) return false;
  const uint32_t limit = negative ? 2147483648u : 2147483647u;
  uint32_t magnitude = 0;
  for (; p != end; ++p) {
    if (*p < '0' || *p > '9') return false;
    const uint32_t digit = uint32_t(*p - '0');
    if (magnitude > (limit - digit) / 10u) return false;
    magnitude = magnitude * 10u + digit;
  }
  out = negative ? int32_t(0u - magnitude) : int32_t(magnitude);
  return true;
}

bool command_parse(const char *line, Command &out) {
  const char *name_end = line;
  while (*name_end != '\0' && *name_end != ',') ++name_end;
  const uint8_t kind = kind_of(code_of(line, name_end));
  if (kind == 0) return false;

  // Split the parameters: begin/end pointers of up to kMaxParams fields.
  const char *field_begin[kMaxParams];
  const char *field_end[kMaxParams];
  uint8_t count = 0;
  const char *p = name_end;
  while (*p == ',') {
    if (count == kMaxParams) return false; // more fields than any command takes
    field_begin[count] = ++p;
    while (*p != '\0' && *p != ',') ++p;
    field_end[count++] = p;
  }

  out.kind = kind;
  out.arg[0] = out.arg[1] = out.arg[2] = 0;
  uint8_t expected = 0;
  if (command_is_move(kind)) expected = 2;
  else if (kind == CMD_VEL) expected = 3;
  else if (kind == CMD_TMOTOR) expected = 2;
  if (count != expected) return false;

  if (kind == CMD_TMOTOR) {
    if (!parse_wheel(field_begin[0], field_end[0], out.arg[0])) return false;
    if (!parse_int32(field_begin[1], field_end[1], out.arg[1])) return false;
    out.arg[1] = clamp32(out.arg[1], -255, 255);
    return true;
  }
  for (uint8_t i = 0; i < count; ++i) {
    if (!parse_int32(field_begin[i], field_end[i], out.arg[i])) return false;
  }
  if (command_is_move(kind)) {
    const int32_t ticks = out.arg[1];
    if (ticks == 0 || (ticks < 0 && kind != CMD_TURN)) return false;
    out.arg[0] = clamp32(out.arg[0], MOVE_SPEED_MIN, MOVE_SPEED_MAX);
  } else if (kind == CMD_VEL) {
    out.arg[0] = clamp32(out.arg[0], -VEL_LINEAR_LIMIT_MM_S, VEL_LINEAR_LIMIT_MM_S);
    out.arg[1] = clamp32(out.arg[1], -VEL_LINEAR_LIMIT_MM_S, VEL_LINEAR_LIMIT_MM_S);
    out.arg[2] = clamp32(out.arg[2], -VEL_ANGULAR_LIMIT_MRAD_S, VEL_ANGULAR_LIMIT_MRAD_S);
  }
  return true;
}
