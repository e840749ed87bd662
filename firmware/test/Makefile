# Host tests: every core/*.cpp and every test_*.cpp in one GoogleTest binary,
# built twice (strict warnings; address+undefined sanitizers) and run both.
#   make -C firmware/test            build and run everything
#   make -C firmware/test build      build only
HERE := $(abspath $(dir $(lastword $(MAKEFILE_LIST))))
SRC := $(abspath $(HERE)/../mecbot/src)
BUILD := $(abspath $(HERE)/../build/host)

CXX ?= g++
CORE_SRCS := $(wildcard $(SRC)/core/*.cpp)
TEST_SRCS := $(wildcard $(HERE)/test_*.cpp) $(HERE)/fake_port.cpp
# Extra sources to link (e.g. a local stand-in for a module not written yet).
EXTRA_SRCS ?=

WARN := -Wall -Wextra -Werror
# -g1: line tables for readable backtraces. The strict build is optimised (-O1) for
# the warnings that need the optimiser (-Wmaybe-uninitialized under -Werror); the
# sanitised one is not: ASan and UBSan check every access either way, and at -O1
# with full -g it took four times as long to compile (12.5 s against 3.2 s per test
# file here), most of make test's CPU beside pytest.
COMMON := -I$(SRC) -I$(HERE) -g1 -MMD -MP
STRICT_OPT := -O1
SAN_OPT := -O0
# The core must stay within C++11 (avr-gcc 5.4); gtest itself needs C++14+.
CORE_STD := -std=gnu++11 -fno-exceptions -fno-rtti
TEST_STD := -std=gnu++17
SAN := -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer
LDLIBS := -lgtest -lgtest_main -pthread

STRICT_BIN := $(BUILD)/strict/mecbot_tests
SAN_BIN := $(BUILD)/asan/mecbot_tests

obj = $(patsubst $(HERE)/%.cpp,$(BUILD)/$(1)/test/%.o,$(patsubst $(SRC)/%.cpp,$(BUILD)/$(1)/src/%.o,$(2)))
extra = $(patsubst /%.cpp,$(BUILD)/$(1)/extra/%.o,$(EXTRA_SRCS))
STRICT_CORE_OBJS := $(call obj,strict,$(CORE_SRCS)) $(call extra,strict)
STRICT_TEST_OBJS := $(call obj,strict,$(TEST_SRCS))
SAN_CORE_OBJS := $(call obj,asan,$(CORE_SRCS)) $(call extra,asan)
SAN_TEST_OBJS := $(call obj,asan,$(TEST_SRCS))

.PHONY: all run build clean
all: run

build: $(STRICT_BIN) $(SAN_BIN)

run: build
	$(STRICT_BIN)
	$(SAN_BIN)

$(STRICT_BIN): $(STRICT_CORE_OBJS) $(STRICT_TEST_OBJS)
	$(CXX) -o $@ $^ $(LDLIBS)

$(SAN_BIN): $(SAN_CORE_OBJS) $(SAN_TEST_OBJS)
	$(CXX) $(SAN) -o $@ $^ $(LDLIBS)

$(BUILD)/strict/src/%.o: $(SRC)/%.cpp
	@mkdir -p $(dir $@)
	$(CXX) $(CORE_STD) $(WARN) $(STRICT_OPT) $(COMMON) -c $< -o $@

$(BUILD)/strict/test/%.o: $(HERE)/%.cpp
	@mkdir -p $(dir $@)
	$(CXX) $(TEST_STD) $(WARN) $(STRICT_OPT) $(COMMON) -c $< -o $@

$(BUILD)/asan/src/%.o: $(SRC)/%.cpp
	@mkdir -p $(dir $@)
	$(CXX) $(CORE_STD) $(WARN) $(SAN) $(SAN_OPT) $(COMMON) -c $< -o $@

$(BUILD)/asan/test/%.o: $(HERE)/%.cpp
	@mkdir -p $(dir $@)
	$(CXX) $(TEST_STD) $(WARN) $(SAN) $(SAN_OPT) $(COMMON) -c $< -o $@

# Stand-ins given by absolute path outside the tree land under extra/.
$(BUILD)/strict/extra/%.o: /%.cpp
	@mkdir -p $(dir $@)
	$(CXX) $(CORE_STD) $(WARN) $(STRICT_OPT) $(COMMON) -c $< -o $@

$(BUILD)/asan/extra/%.o: /%.cpp
	@mkdir -p $(dir $@)
	$(CXX) $(CORE_STD) $(WARN) $(SAN) $(SAN_OPT) $(COMMON) -c $< -o $@

clean:
	rm -rf $(BUILD)/strict $(BUILD)/asan

-include $(shell find $(BUILD)/strict $(BUILD)/asan -name '*.d' 2>/dev/null)
