// The pile drag of a soft surface (sim_agent.surfaces) as a MuJoCo passive-force plugin, so that a
// walk on it is stepped in C (mujoco.rollout) like any other: every physics step, each foot site
// below the surface (z < radius) feels -drag x its horizontal velocity, scaled by its depth up to
// `depth` (never Coulomb), applied at the site. Built and loaded by sim_agent/pile_drag.py.
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <mujoco/mjplugin.h>
#include <mujoco/mujoco.h>

#define MAX_SITES 8

typedef struct {
  int n;
  int site[MAX_SITES];
  mjtNum drag, depth, radius;
} PileDrag;

static const char* attributes[] = {"sites", "drag", "depth", "radius"};

static int pd_nstate(const mjModel* m, int instance) { return 0; }

static int pd_init(const mjModel* m, mjData* d, int instance) {
  PileDrag* p = (PileDrag*)calloc(1, sizeof(PileDrag));
  if (!p) return -1;
  p->drag = strtod(mj_getPluginConfig(m, instance, "drag"), NULL);
  p->depth = strtod(mj_getPluginConfig(m, instance, "depth"), NULL);
  p->radius = strtod(mj_getPluginConfig(m, instance, "radius"), NULL);
  char names[512];
  strncpy(names, mj_getPluginConfig(m, instance, "sites"), sizeof(names) - 1);
  names[sizeof(names) - 1] = 0;
  for (char* name = strtok(names, " "); name; name = strtok(NULL, " ")) {
    int id = mj_name2id(m, mjOBJ_SITE, name);
    if (id < 0 || p->n == MAX_SITES || !(p->depth > 0)) {
      free(p);
      return -1;
    }
    p->site[p->n++] = id;
  }
  d->plugin_data[instance] = (uintptr_t)p;
  return 0;
}

static void pd_destroy(mjData* d, int instance) {
  free((void*)d->plugin_data[instance]);
  d->plugin_data[instance] = 0;
}

static void pd_copy(mjData* dest, const mjModel* m, const mjData* src, int instance) {
  PileDrag* p = (PileDrag*)malloc(sizeof(PileDrag));
  if (p) memcpy(p, (const void*)src->plugin_data[instance], sizeof(PileDrag));
  dest->plugin_data[instance] = (uintptr_t)p;
}

static void pd_reset(const mjModel* m, mjtNum* state, void* data, int instance) {}

static void pd_compute(const mjModel* m, mjData* d, int instance, int capability_bit) {
  const PileDrag* p = (const PileDrag*)d->plugin_data[instance];
  mjtNum vel[6], force[3], torque[3] = {0, 0, 0};
  for (int i = 0; i < p->n; i++) {
    int s = p->site[i];
    const mjtNum* pos = d->site_xpos + 3 * s;
    mjtNum sink = p->radius - pos[2];
    if (sink <= 0) continue;
    mj_objectVelocity(m, d, mjOBJ_SITE, s, vel, 0);  // world frame: (angular, linear)
    mjtNum k = p->drag * (sink < p->depth ? sink / p->depth : 1.0);
    force[0] = -vel[3] * k;
    force[1] = -vel[4] * k;
    force[2] = 0;  // horizontal
    mj_applyFT(m, d, force, torque, pos, m->site_bodyid[s], d->qfrc_passive);
  }
}

mjPLUGIN_LIB_INIT(dyret_pile_drag) {
  mjpPlugin plugin;
  mjp_defaultPlugin(&plugin);
  plugin.name = "dyret.pile_drag";
  plugin.capabilityflags = mjPLUGIN_PASSIVE;
  plugin.nattribute = sizeof(attributes) / sizeof(attributes[0]);
  plugin.attributes = attributes;
  plugin.nstate = pd_nstate;
  plugin.init = pd_init;
  plugin.destroy = pd_destroy;
  plugin.copy = pd_copy;
  plugin.reset = pd_reset;
  plugin.compute = pd_compute;
  mjp_registerPlugin(&plugin);
}
