# Host build of the exported step and its replay harness (the target build is your own).
CC ?= cc
CFLAGS ?= -std=c99 -Os -Wall -Wextra -Werror

uchain_harness: uchain_host_harness.c uchain_step.c uchain_policy.c uchain_step.h uchain_config.h
	$(CC) $(CFLAGS) -o $@ uchain_host_harness.c uchain_step.c uchain_policy.c

clean:
	rm -f uchain_harness

.PHONY: clean
