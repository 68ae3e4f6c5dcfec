/* TEST FAKE: a host stand-in for the Crazyflie firmware, used only by
 * tests/deploy/test_export_app.py to run the exported app's glue for a few
 * control periods. Not the firmware: it implements the stub declarations of
 * this folder just enough for that test.
 *
 * Usage: fake_app [MY_ID]. The app runs as drone MY_ID (default 1, a relay) of a
 * chain of 4: head 0, relays 1 and 2, base 3. Standard input has one line per
 * control period:
 *   fly host_ctl own_speed front_sent front_rssi front_speed back_sent back_rssi back_speed
 * Before each period the fake sets the parameters uchain.fly and uchain.hostCtl,
 * queues status packets through the app's P2P callback from the head (the
 * "front" columns) and the base (the "back" columns) when sent, plus one from
 * relay 2 on the ground and a foreign packet. After each period it prints one
 * line of key=value pairs: the app's log group, the last setpoint and its
 * priority, the commander priority relaxations, the motors' arming (requests and
 * state, as with CONFIG_MOTORS_REQUIRE_ARMING) and the last broadcast.
 */
#include <setjmp.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "FreeRTOS.h"
#include "app.h"
#include "commander.h"
#include "configblock.h"
#include "log.h"
#include "param.h"
#include "pm.h"
#include "queue.h"
#include "radiolink.h"
#include "supervisor.h"
#include "task.h"

extern const struct stub_log_entry stub_log_uchain[];
extern const struct stub_param_entry stub_param_uchain[];

#define FAKE_QUEUE_BYTES 4096
#define FAKE_ADDRESS_PREFIX 0xE7E7E7E700ULL
#define FAKE_HEAD_ID 0
#define FAKE_IDLE_RELAY_ID 2
#define FAKE_BASE_ID 3
#define FAKE_BATTERY_V 3.95f

struct QueueDefinition {
  unsigned char bytes[FAKE_QUEUE_BYTES];
  UBaseType_t item_size, length, head, count;
};
static struct QueueDefinition the_queue;
static P2PCallback p2p_callback;
static jmp_buf finished;
static long period = -1;
static TickType_t now;
static float own_speed_mps;
static setpoint_t last_setpoint;
static int setpoints_this_period;
static P2PPacket last_broadcast;
static int broadcasts_this_period;
static int relaxations;
static int last_priority = -1;
static int arm_requests;
static bool armed;
static uint64_t my_address = FAKE_ADDRESS_PREFIX | 1u;

QueueHandle_t xQueueCreate(UBaseType_t uxQueueLength, UBaseType_t uxItemSize)
{
  if (uxQueueLength * uxItemSize > FAKE_QUEUE_BYTES) {
    return NULL;
  }
  the_queue.item_size = uxItemSize;
  the_queue.length = uxQueueLength;
  return &the_queue;
}

BaseType_t xQueueSend(QueueHandle_t q, const void *item, TickType_t wait)
{
  (void)wait;
  if (q->count == q->length) {
    return pdFALSE;
  }
  memcpy(q->bytes + ((q->head + q->count) % q->length) * q->item_size, item, q->item_size);
  q->count++;
  return pdTRUE;
}

BaseType_t xQueueReceive(QueueHandle_t q, void *buffer, TickType_t wait)
{
  (void)wait;
  if (q->count == 0) {
    return pdFALSE;
  }
  memcpy(buffer, q->bytes + q->head * q->item_size, q->item_size);
  q->head = (q->head + 1) % q->length;
  q->count--;
  return pdTRUE;
}

void p2pRegisterCB(P2PCallback cb) { p2p_callback = cb; }

bool radiolinkSendP2PPacketBroadcast(P2PPacket *p2pp)
{
  last_broadcast = *p2pp;
  broadcasts_this_period++;
  return true;
}

void commanderSetSetpoint(setpoint_t *setpoint, int priority)
{
  last_priority = priority;
  last_setpoint = *setpoint;
  setpoints_this_period++;
}

void commanderRelaxPriority(void) { relaxations++; }

bool supervisorRequestArming(const bool doArm)
{
  arm_requests++;
  armed = doArm;
  return true;
}

uint64_t configblockGetRadioAddress(void) { return my_address; }
logVarId_t logGetVarId(const char *group, const char *name)
{
  (void)group;
  (void)name;
  return 1;
}
float logGetFloat(logVarId_t varid)
{
  (void)varid;
  return own_speed_mps;
}
float pmGetBatteryVoltage(void) { return FAKE_BATTERY_V; }
TickType_t xTaskGetTickCount(void) { return now; }
void vTaskDelay(const TickType_t ticks) { now += ticks; }

int consolePrintf(const char *fmt, ...)
{
  va_list args;
  int n;
  va_start(args, fmt);
  n = vfprintf(stderr, fmt, args);
  va_end(args);
  return n;
}

static void *param_address(const char *name)
{
  int i;
  for (i = 1; stub_param_uchain[i].name != NULL; i++) {
    if (strcmp(stub_param_uchain[i].name, name) == 0) {
      return stub_param_uchain[i].address;
    }
  }
  fprintf(stderr, "fake: no parameter uchain.%s\n", name);
  longjmp(finished, 2);
}

static void send_status(uint8_t id, uint8_t state, uint8_t rssi, float speed, uint8_t magic)
{
  P2PPacket p;
  memset(&p, 0, sizeof p);
  p.port = 0;
  p.rssi = rssi;
  p.data[0] = magic;
  p.data[1] = 1;
  p.data[2] = id;
  p.data[3] = state;
  memcpy(&p.data[5], &speed, sizeof speed);
  p.size = 21;
  p2p_callback(&p);
}

static void report(void)
{
  int i;
  float vx = last_setpoint.velocity.x, z = last_setpoint.position.z, speed;
  printf("period=%ld", period);
  for (i = 1; stub_log_uchain[i].name != NULL; i++) {
    const struct stub_log_entry *e = &stub_log_uchain[i];
    if (e->type == LOG_FLOAT) {
      printf(" %s=%.9g", e->name, (double)*(const float *)e->address);
    } else if (e->type == LOG_UINT16) {
      printf(" %s=%u", e->name, (unsigned)*(const uint16_t *)e->address);
    } else {
      printf(" %s=%u", e->name, (unsigned)*(const uint8_t *)e->address);
    }
  }
  memcpy(&speed, &last_broadcast.data[5], sizeof speed);
  printf(" setpoints=%d vx=%.9g z=%.9g zmode=%d body=%d priority=%d relaxations=%d arm_requests=%d armed=%d",
         setpoints_this_period, (double)vx, (double)z, (int)last_setpoint.mode.z,
         (int)last_setpoint.velocity_body, last_priority, relaxations, arm_requests, (int)armed);
  printf(" broadcasts=%d size=%u magic=%u sender=%u sent_state=%u sent_speed=%.9g\n",
         broadcasts_this_period, (unsigned)last_broadcast.size, (unsigned)last_broadcast.data[0],
         (unsigned)last_broadcast.data[2], (unsigned)last_broadcast.data[3], (double)speed);
  setpoints_this_period = 0;
  broadcasts_this_period = 0;
}

void vTaskDelayUntil(TickType_t *const previous, const TickType_t increment)
{
  int fly, host_control, front_sent, back_sent;
  unsigned front_rssi, back_rssi;
  float front_speed, back_speed;
  if (period >= 0) {
    report();
  }
  period++;
  *previous += increment;
  now = *previous;
  if (scanf("%d %d %f %d %u %f %d %u %f", &fly, &host_control, &own_speed_mps, &front_sent, &front_rssi,
            &front_speed, &back_sent, &back_rssi, &back_speed) != 9) {
    longjmp(finished, 1);
  }
  *(uint8_t *)param_address("fly") = (uint8_t)fly;
  *(uint8_t *)param_address("hostCtl") = (uint8_t)host_control;
  if (front_sent) {
    send_status(FAKE_HEAD_ID, 2, (uint8_t)front_rssi, front_speed, 0x55);
  }
  if (back_sent) {
    send_status(FAKE_BASE_ID, 0, (uint8_t)back_rssi, back_speed, 0x55);
  }
  send_status(FAKE_IDLE_RELAY_ID, 0, 45, 0.0f, 0x55);
  /* a foreign packet the app must ignore */
  send_status(FAKE_HEAD_ID, 2, 1, 9.0f, 0x42);
}

int main(int argc, char **argv)
{
  int why;
  if (argc > 1) {
    my_address = FAKE_ADDRESS_PREFIX | (uint64_t)(atoi(argv[1]) & 0x0F);
  }
  why = setjmp(finished);
  if (why == 0) {
    appMain();
  }
  return why == 1 ? 0 : why;
}
