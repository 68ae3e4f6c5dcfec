# U-Chain relay app, built out of tree against the Bitcraze crazyflie-firmware.
#   make CRAZYFLIE_BASE=/path/to/crazyflie-firmware
# The firmware's Kbuild reads Kbuild and src/Kbuild here; app-config enables
# the app layer.
CRAZYFLIE_BASE ?= ../crazyflie-firmware

# this folder, also under make -C (where $(PWD) is the caller's)
OOT := $(CURDIR)
OOT_CONFIG := $(OOT)/app-config
EXTRA_CFLAGS += -I$(OOT)/src

include $(CRAZYFLIE_BASE)/tools/make/oot.mk

# make check-firmware CRAZYFLIE_BASE=/path/to/crazyflie-firmware
# builds cf2 with this app against that checkout (the firmware compiles with -Werror)
# and checks that the image holds the app.
NM ?= arm-none-eabi-nm
IMAGE := build/cf2.elf
IMAGE_SYMBOLS := appMain p2p_received uchain_step uchain_policy_act __logs_uchain __params_uchain

check-firmware: all
	@$(NM) $(IMAGE) > build/cf2.symbols
	@for symbol in $(IMAGE_SYMBOLS); do \
		grep -q " $$symbol$$" build/cf2.symbols || { echo "check-firmware: no $$symbol in $(IMAGE)"; exit 1; }; \
	done
	@echo "check-firmware: $(IMAGE) holds the app (firmware $$(git -C $(CRAZYFLIE_BASE) describe --tags --always 2>/dev/null || echo of unknown version))"

.PHONY: check-firmware
