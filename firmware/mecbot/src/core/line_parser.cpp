#include "line_parser.h"

LineEvent LineParser::feed(uint8_t byte) {
  if (ready_) {
    ready_ = false;
    length_ = 0;
  }
  if (byte == '\n' || byte == '\r') {
    if (overflow_) {
      overflow_ = false;
      length_ = 0;
      return LINE_OVERFLOW;
    }
    if (length_ == 0) return LINE_NONE; // empty line (or the \n of \r\n)
    buffer_[length_] = '\0';
    ready_ = true;
    return LINE_READY;
  }
  if (overflow_) return LINE_NONE; // swallow the rest of the long line
  if (length_ >= LINE_BUFFER_SIZE - 1) {
    overflow_ = true;
    length_ = 0;
    return LINE_NONE;
  }
  // A NUL would end the C string early and hide the rest of the line from the
  // command parser; store it as another invalid byte instead.
  buffer_[length_++] = byte == 0 ? char(0x7F) : char(byte);
  return LINE_NONE;
}
