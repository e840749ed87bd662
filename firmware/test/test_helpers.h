// Shared fixture: a booted firmware on the fake port, output cleared.
#ifndef MECBOT_TEST_HELPERS_H
#define MECBOT_TEST_HELPERS_H

#include <gtest/gtest.h>
#include <string>
#include <vector>

#include "core/app.h"
#include "core/robot.h"
#include "fake_port.h"

typedef std::vector<std::string> Lines;

class Booted : public ::testing::Test {
protected:
  void SetUp() override {
    fake::reset();
    app_init();
    fake::take_lines();
  }
  // Sends `text` and returns what the firmware printed in reply, at once.
  Lines reply(const std::string &text) {
    fake::send(text);
    return fake::take_lines();
  }
  // Lines printed during the next `ms` of simulated time.
  Lines run(uint32_t ms) {
    fake::run_ms(ms);
    return fake::take_lines();
  }
};

inline bool starts_with(const std::string &s, const std::string &prefix) {
  return s.compare(0, prefix.size(), prefix) == 0;
}

// Lines that do not start with any of the given prefixes (telemetry filter).
inline Lines without(const Lines &lines, const std::vector<std::string> &prefixes) {
  Lines out;
  for (const std::string &l : lines) {
    bool skip = false;
    for (const std::string &p : prefixes) skip = skip || starts_with(l, p);
    if (!skip) out.push_back(l);
  }
  return out;
}

inline Lines only(const Lines &lines, const std::string &prefix) {
  Lines out;
  for (const std::string &l : lines) {
    if (starts_with(l, prefix)) out.push_back(l);
  }
  return out;
}

#endif
