// The documented firmware output lines (msg_docs/protocol.md) as tiny
// patterns, and a matcher. Pattern language: literal characters, %i signed
// decimal int32, %u unsigned decimal uint32, %w wheel name (FL FR RL RR),
// %d one digit 1..9, %V the four ",FL:%i,RL:%i,RR:%i,FR:%i" of the CALIB lines.
#ifndef MECBOT_FUZZ_LINE_FORMS_H
#define MECBOT_FUZZ_LINE_FORMS_H

#include <stdint.h>

namespace fuzz {

// Returns a SEEN_* bit for the line's kind, or 0 when it is none of the
// documented forms.
uint32_t classify_line(const char *line);

} // namespace fuzz

#endif
