/* TEST STUB: minimal declarations of the Crazyflie firmware API, only so that the
 * exported app compiles on a host in the tests (gcc -std=c99 -Wall -Werror -c).
 * Not the firmware: names and signatures follow bitcraze/crazyflie-firmware. */
#ifndef STUB_RADIOLINK_H
#define STUB_RADIOLINK_H
#include <stdbool.h>
#include <stdint.h>
#define P2P_MAX_DATA_SIZE 60
typedef struct _P2PPacket {
  uint8_t size;
  uint8_t rssi;
  union {
    struct {
      uint8_t port;
      uint8_t data[P2P_MAX_DATA_SIZE];
    };
    uint8_t raw[P2P_MAX_DATA_SIZE + 1];
  };
} __attribute__((packed)) P2PPacket;
typedef void (*P2PCallback)(P2PPacket *);
bool radiolinkSendP2PPacketBroadcast(P2PPacket *p2pp);
void p2pRegisterCB(P2PCallback cb);
#endif
