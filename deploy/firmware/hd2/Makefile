# Host build of the portable codec and its test program (the sketch itself needs the
# Arduino toolchain; see README.md).
#
#   make            build test_codec
#   make test       run the self-tests (CRC-32, SHA-256, HMAC RFC 4231, round trips, replay)
#   make vectors    run the shared-vector cross-check (needs Python with hd2ctl installed)
#   make clean

CC ?= cc
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -pedantic -Wshadow -Wconversion -Wsign-conversion -O2
PYTHON ?= python3
REPO := $(abspath ../../..)

.PHONY: all test vectors clean

all: test_codec

test_codec: test_codec.c hd2_codec.c hd2_codec.h
	$(CC) $(CFLAGS) -o $@ test_codec.c hd2_codec.c

test: test_codec
	./test_codec

vectors:
	cd $(REPO) && $(PYTHON) -m pytest -q tests/unit/test_firmware_codec.py

clean:
	rm -f test_codec
