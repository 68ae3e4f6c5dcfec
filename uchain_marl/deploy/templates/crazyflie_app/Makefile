# U-Chain relay app, built out of tree against the Bitcraze crazyflie-firmware.
#   make CRAZYFLIE_BASE=/path/to/crazyflie-firmware
# The firmware's Kbuild reads Kbuild and src/Kbuild here; app-config enables
# the app layer.
CRAZYFLIE_BASE ?= ../crazyflie-firmware

OOT_CONFIG := $(PWD)/app-config
EXTRA_CFLAGS += -I$(PWD)/src

include $(CRAZYFLIE_BASE)/tools/make/oot.mk
