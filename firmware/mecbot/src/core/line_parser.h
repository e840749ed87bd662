// Line framing: bytes in, whole command lines out. One fixed buffer, no heap.
// A line ends at '\n' or '\r' (so "\r\n" is a line plus an empty line, and
// empty lines are dropped). At most LINE_BUFFER_SIZE-1 characters fit; a
// longer line is discarded whole and reported once, at its terminator.
#ifndef MECBOT_CORE_LINE_PARSER_H
#define MECBOT_CORE_LINE_PARSER_H

#include <stdint.h>
#include "../config.h"

enum LineEvent : uint8_t {
  LINE_NONE,     // byte stored (or empty line ignored)
  LINE_READY,    // text()/length() hold a complete line, valid until next feed()
  LINE_OVERFLOW, // a too-long line ended; it was discarded
};

class LineParser {
public:
  LineEvent feed(uint8_t byte);
  const char *text() const { return buffer_; }
  uint8_t length() const { return length_; }

private:
  char buffer_[LINE_BUFFER_SIZE] = {}; // 31 characters + NUL
  uint8_t length_ = 0;
  bool overflow_ = false;
  bool ready_ = false; // last feed() returned a line: start over on next byte
};

#endif
