# libFuzzer target on the host build of the firmware core (parser, state
# machine, control, calibration, settings); see fuzz_app.cpp for the input
# layout and the invariants. clang 14 with libFuzzer, ASan and UBSan.
#   make -C firmware/fuzz smoke   fixed run: FUZZ_RUNS inputs, -seed=1, from the seeds (CI)
#   make -C firmware/fuzz long    FUZZ_SECONDS (default 600) on a corpus kept in build/
#   make -C firmware/fuzz build   just the binary
#   make -C firmware/fuzz replay  run every file in regressions/ and corpus/ once
#   make -C firmware/fuzz open    reproducers of bugs not fixed yet (open/): fail until fixed;
# (firmware/Makefile: `make -C firmware fuzz-smoke` / `fuzz-long` call these.)
HERE := $(abspath $(dir $(lastword $(MAKEFILE_LIST))))
SRC := $(abspath $(HERE)/../mecbot/src)
BUILD := $(abspath $(HERE)/../build/fuzz)

CLANGXX ?= clang++
FUZZ_RUNS ?= 40000
FUZZ_SMOKE_MAX_SECONDS ?= 55
FUZZ_SECONDS ?= 600
# The chip-brake invariant holds since the brake-retry fix: always checked.
FUZZ_FLAGS ?= -DFUZZ_CHECK_CHIP_BRAKE
# An input may use up to 90 s of simulated time; a few ms of CPU normally.
FUZZ_OPTS := -max_len=512 -timeout=10 -rss_limit_mb=1024 -dict=$(HERE)/mecbot.dict \
             -print_final_stats=1

SAN := -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer
COMMON := -g -O1 -I$(SRC) -I$(HERE) -Wall -Wextra $(SAN) $(FUZZ_FLAGS)
CORE_SRCS := $(wildcard $(SRC)/core/*.cpp)
FUZZ_SRCS := $(HERE)/fuzz_app.cpp $(HERE)/fuzz_port.cpp $(HERE)/line_forms.cpp
CORE_OBJS := $(patsubst $(SRC)/core/%.cpp,$(BUILD)/core/%.o,$(CORE_SRCS))
FUZZ_OBJS := $(patsubst $(HERE)/%.cpp,$(BUILD)/%.o,$(FUZZ_SRCS))
BIN := $(BUILD)/mecbot_fuzz

.PHONY: all build smoke long replay open clean
all: smoke
build: $(BIN)

$(BIN): $(CORE_OBJS) $(FUZZ_OBJS)
	$(CLANGXX) $(SAN) -o $@ $^

# The core must stay within C++11 (avr-gcc 5.4).
$(BUILD)/core/%.o: $(SRC)/core/%.cpp
	@mkdir -p $(dir $@)
	$(CLANGXX) -std=gnu++11 -fno-exceptions -fno-rtti $(COMMON) -MMD -MP -c $< -o $@

$(BUILD)/%.o: $(HERE)/%.cpp
	@mkdir -p $(dir $@)
	$(CLANGXX) -std=gnu++17 $(COMMON) -MMD -MP -c $< -o $@

# Known crashers found earlier: must pass before any new fuzzing.
replay: $(BIN)
	$(BIN) $(FUZZ_OPTS) -runs=1 $(wildcard $(HERE)/regressions/*) $(wildcard $(HERE)/corpus/*)

# Deterministic: fresh work corpus, fixed seed and run count (time cap only
# as a guard on a very slow machine). New inputs land in build/, never in git.
smoke: replay
	@rm -rf $(BUILD)/smoke-corpus && mkdir -p $(BUILD)/smoke-corpus
	cd $(BUILD) && $(BIN) $(FUZZ_OPTS) -seed=1 -runs=$(FUZZ_RUNS) \
	    -max_total_time=$(FUZZ_SMOKE_MAX_SECONDS) $(BUILD)/smoke-corpus $(HERE)/corpus

long: replay
	@mkdir -p $(BUILD)/long-corpus
	cd $(BUILD) && $(BIN) $(FUZZ_OPTS) -max_total_time=$(FUZZ_SECONDS) \
	    $(BUILD)/long-corpus $(HERE)/corpus

# Open bugs: each file in open/ must stop crashing once its bug is fixed;
# then move it to regressions/ (and, for the chip-brake one, turn the check on).
open:
	$(MAKE) build BUILD=$(BUILD)/strict
	@fail=0; for f in $(wildcard $(HERE)/open/*); do \
	  if $(BUILD)/strict/mecbot_fuzz -runs=1 $$f >/dev/null 2>$(BUILD)/open.log; \
	  then echo "FIXED (move to regressions/): $$(basename $$f)"; \
	  else echo "STILL FAILS: $$(basename $$f): $$(grep -m1 'INVARIANT\|runtime error' $(BUILD)/open.log)"; fail=1; fi; \
	done; exit $$fail

clean:
	rm -rf $(BUILD)

-include $(shell find $(BUILD) -name '*.d' 2>/dev/null)
