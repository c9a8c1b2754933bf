// seqgrasp.osc: the Panda's operational-space controller (robosuite OSC_POSE) as a MuJoCo
// actuator plugin, so that a control step is one mj_step(m, d, nstep) with no Python per
// physics step.
//
// The law is that of seqgrasp_env/controller.py (OperationalSpaceController.compute_torque),
// evaluated inside mj_fwdActuation, i.e. on the same state as the Python controller sees
// between mj_step1 and mj_step2:
//
//   e      = [p* - p, R (q* (-) q)]                 site pose error, world frame, each part
//                                                   clipped to max_pos_error / max_ori_error
//   F      = Lambda (kp e - kd J qdot),             kd = 2 zeta sqrt(kp)
//   tau    = J^T F + N^T M (kp_null (q_rest - q) - kd_null qdot) + qfrc_bias
//   N^T    = I - J^T Lambda J M^-1,  Lambda = (J M^-1 J^T)^-1,  kd_null = 2 sqrt(kp_null)
//
// with J the 6 x 7 arm columns of the site Jacobian, M the 7 x 7 arm block of the joint-space
// inertia (d->M) and tau clipped to torque_limit.
//
// Model contract (checked at mjData creation, init fails with a warning otherwise):
// - exactly 7 actuators reference the instance, each with a joint transmission on a hinge or
//   slide joint (one control, one force output, nonzero gear); in actuator-id order they are
//   the arm joints 1..7;
// - their 7 controls, in actuator-id order, carry the target: position (3, world frame) then
//   quaternion (4, w x y z; all zeros means identity, the scale does not matter);
// - config attributes (strings): site (name of the controlled site), kp_pos, kp_ori,
//   damping_ratio, kp_null, max_pos_error, max_ori_error (numbers), rest (7 numbers: the
//   null-space posture), torque_limit (7 numbers, symmetric limits; optional: without it the
//   actuators' forcerange applies, which MuJoCo enforces after the plugin anyway).
// The plugin writes d->actuator_force of its actuators (joint torque / gear). It holds no
// state (nstate 0): its per-mjData data is the parsed configuration only.
//
// Where that configuration lives: not behind d->plugin_data. Every copy of an mjData carries
// plugin_data over byte for byte (the Python bindings' pickle writes the whole mjData buffer
// and reads it back over a fresh mj_makeData; a byte copy does the same), so a pointer kept
// there ends up in two mjData (both free it: double free) or in another process (a dangling
// address). The configuration is owned instead by a process-wide table keyed by the mjData
// address and the instance: init adds the entry, destroy removes and frees that entry only,
// compute looks it up (and builds it from the model if an mjData reaches compute without one),
// plugin_data stays 0. A copy of any kind therefore never shares or frees another's. The
// lookup is a lock and a probe per compute (tens of ns beside a ~20 us mj_step). Not in
// plugin_state either: that is part of the mjSTATE_INTEGRATION state the datasets record, whose
// layout must stay that of the motor model.

#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <mujoco/mujoco.h>

#define NARM 7
#define NTASK 6
#define MAXMENTRY (NARM * (NARM + 1) / 2)

static const char* const kAttributes[] = {
  "site", "kp_pos", "kp_ori", "damping_ratio", "kp_null", "max_pos_error", "max_ori_error",
  "rest", "torque_limit",
};
#define NATTRIBUTE ((int)(sizeof(kAttributes) / sizeof(kAttributes[0])))

typedef struct {
  int site;
  int actuator[NARM];   // actuator ids, ascending
  int ctrladr[NARM];    // their control addresses
  int outadr[NARM];     // their force-output addresses
  int dof[NARM];        // dof of each actuated joint
  int qposadr[NARM];    // qpos address of each actuated joint
  mjtNum gear[NARM];
  mjtNum kp[NTASK], kd[NTASK];
  mjtNum kp_null, kd_null;
  mjtNum max_pos_error, max_ori_error;
  mjtNum rest[NARM];
  int limited;
  mjtNum limit[NARM];
  // arm block of the sparse inertia d->M: entries (madr[k]) land at (mrow[k], mcol[k])
  int nmentry;
  int madr[MAXMENTRY], mrow[MAXMENTRY], mcol[MAXMENTRY];
} OSC;


// ------------------------------------------------------------------------ configuration

static int read_number(const mjModel* m, int instance, const char* name, mjtNum* out,
                       char* err, size_t nerr) {
  const char* value = mj_getPluginConfig(m, instance, name);
  if (!value || !value[0]) {
    snprintf(err, nerr, "missing attribute '%s'", name);
    return -1;
  }
  char* end = NULL;
  double v = strtod(value, &end);
  while (end && (*end == ' ' || *end == '\t')) end++;
  if (end == value || (end && *end) || !isfinite(v)) {
    snprintf(err, nerr, "attribute '%s' is not a finite number: '%s'", name, value);
    return -1;
  }
  *out = v;
  return 0;
}

// Returns 1 if present and parsed, 0 if absent (and optional), -1 on error.
static int read_vector(const mjModel* m, int instance, const char* name, mjtNum* out, int n,
                       int optional, char* err, size_t nerr) {
  const char* value = mj_getPluginConfig(m, instance, name);
  if (!value || !value[0]) {
    if (optional) return 0;
    snprintf(err, nerr, "missing attribute '%s'", name);
    return -1;
  }
  const char* p = value;
  for (int i = 0; i < n; i++) {
    char* end = NULL;
    double v = strtod(p, &end);
    if (end == p || !isfinite(v)) {
      snprintf(err, nerr, "attribute '%s' needs %d finite numbers: '%s'", name, n, value);
      return -1;
    }
    out[i] = v;
    p = end;
  }
  while (*p == ' ' || *p == '\t' || *p == '\n') p++;
  if (*p) {
    snprintf(err, nerr, "attribute '%s' has more than %d numbers: '%s'", name, n, value);
    return -1;
  }
  return 1;
}

static int configure(const mjModel* m, int instance, OSC* c, char* err, size_t nerr) {
  // controlled site
  const char* site = mj_getPluginConfig(m, instance, "site");
  if (!site || !site[0]) {
    snprintf(err, nerr, "missing attribute 'site'");
    return -1;
  }
  c->site = mj_name2id(m, mjOBJ_SITE, site);
  if (c->site < 0) {
    snprintf(err, nerr, "site '%s' not found", site);
    return -1;
  }

  // gains and clipping
  mjtNum kp_pos, kp_ori, zeta;
  if (read_number(m, instance, "kp_pos", &kp_pos, err, nerr) ||
      read_number(m, instance, "kp_ori", &kp_ori, err, nerr) ||
      read_number(m, instance, "damping_ratio", &zeta, err, nerr) ||
      read_number(m, instance, "kp_null", &c->kp_null, err, nerr) ||
      read_number(m, instance, "max_pos_error", &c->max_pos_error, err, nerr) ||
      read_number(m, instance, "max_ori_error", &c->max_ori_error, err, nerr)) {
    return -1;
  }
  if (kp_pos <= 0 || kp_ori <= 0 || zeta <= 0 || c->max_pos_error <= 0 ||
      c->max_ori_error <= 0 || c->kp_null < 0) {
    snprintf(err, nerr, "kp_pos, kp_ori, damping_ratio, max_pos_error, max_ori_error must be "
             "> 0 and kp_null >= 0");
    return -1;
  }
  for (int i = 0; i < NTASK; i++) {
    c->kp[i] = i < 3 ? kp_pos : kp_ori;
    c->kd[i] = 2.0 * zeta * sqrt(c->kp[i]);
  }
  c->kd_null = 2.0 * sqrt(c->kp_null);
  if (read_vector(m, instance, "rest", c->rest, NARM, 0, err, nerr) < 0) {
    return -1;
  }
  int has_limit = read_vector(m, instance, "torque_limit", c->limit, NARM, 1, err, nerr);
  if (has_limit < 0) {
    return -1;
  }

  // the actuators of this instance, in id order
  int n = 0;
  for (int i = 0; i < m->nactuator; i++) {
    if (m->actuator_plugin[i] != instance) continue;
    if (n == NARM) {
      snprintf(err, nerr, "more than %d actuators reference the instance", NARM);
      return -1;
    }
    if (m->actuator_trntype[i] != mjTRN_JOINT) {
      snprintf(err, nerr, "actuator %d: transmission must be a joint", i);
      return -1;
    }
    int jnt = m->actuator_trnid[2 * i];
    if (jnt < 0 || (m->jnt_type[jnt] != mjJNT_HINGE && m->jnt_type[jnt] != mjJNT_SLIDE)) {
      snprintf(err, nerr, "actuator %d: joint must be a hinge or a slide", i);
      return -1;
    }
    if (m->actuator_ctrlnum[i] != 1 || m->actuator_outnum[i] != 1) {
      snprintf(err, nerr, "actuator %d: needs one control and one force output", i);
      return -1;
    }
    c->actuator[n] = i;
    c->ctrladr[n] = m->actuator_ctrladr[i];
    c->outadr[n] = m->actuator_outadr[i];
    c->gear[n] = m->actuator_gear[6 * m->actuator_outadr[i]];
    if (c->gear[n] == 0) {
      snprintf(err, nerr, "actuator %d: zero gear", i);
      return -1;
    }
    c->dof[n] = m->jnt_dofadr[jnt];
    c->qposadr[n] = m->jnt_qposadr[jnt];
    n++;
  }
  if (n != NARM) {
    snprintf(err, nerr, "%d actuators reference the instance, need %d", n, NARM);
    return -1;
  }

  // torque limits: the attribute, else the forcerange (in joint torque units)
  c->limited = 1;
  if (has_limit == 0) {
    for (int k = 0; k < NARM; k++) {
      int a = c->actuator[k];
      if (!m->actuator_forcelimited[a]) {
        c->limited = 0;
        break;
      }
      const mjtNum* fr = m->actuator_forcerange + 2 * a;
      c->limit[k] = mju_min(-fr[0], fr[1]) * mju_abs(c->gear[k]);
    }
  }
  for (int k = 0; c->limited && k < NARM; k++) {
    if (c->limit[k] < 0) {
      snprintf(err, nerr, "torque limits must be >= 0");
      return -1;
    }
  }

  // arm block of the sparse (CSR, lower triangle) inertia
  int armidx[NARM];
  c->nmentry = 0;
  for (int i = 0; i < NARM; i++) armidx[i] = c->dof[i];
  for (int i = 0; i < NARM; i++) {
    int row = c->dof[i];
    int adr = m->M_rowadr[row];
    for (int k = 0; k < m->M_rownnz[row]; k++) {
      int col = m->M_colind[adr + k];
      for (int j = 0; j < NARM; j++) {
        if (armidx[j] == col) {
          if (c->nmentry == MAXMENTRY) {
            snprintf(err, nerr, "unexpected inertia sparsity");
            return -1;
          }
          c->madr[c->nmentry] = adr + k;
          c->mrow[c->nmentry] = i;
          c->mcol[c->nmentry] = j;
          c->nmentry++;
        }
      }
    }
  }
  return 0;
}


// ------------------------------------------------------------------------ the law

static void compute(const mjModel* m, mjData* d, const OSC* c) {
  const int nv = m->nv;
  mjtNum J[NTASK * NARM], M[NARM * NARM], L[NARM * NARM], JM[NTASK * NARM];
  mjtNum A[NTASK * NTASK], qvel[NARM], bias[NARM], tau[NARM];
  mjtNum err[NTASK], quat[4], dq[3], tq[4], v[NTASK], f[NTASK], tmp[NARM];

  // Jacobian of the site, arm columns
  mj_markStack(d);
  mjtNum* jac = mj_stackAllocNum(d, 6 * nv);
  mj_jacSite(m, d, jac, jac + 3 * nv, c->site);
  for (int r = 0; r < NTASK; r++) {
    for (int k = 0; k < NARM; k++) {
      J[r * NARM + k] = jac[r * nv + c->dof[k]];
    }
  }
  mj_freeStack(d);

  // arm block of the inertia, velocities, bias forces
  mju_zero(M, NARM * NARM);
  for (int k = 0; k < c->nmentry; k++) {
    mjtNum val = d->M[c->madr[k]];
    M[c->mrow[k] * NARM + c->mcol[k]] = val;
    M[c->mcol[k] * NARM + c->mrow[k]] = val;
  }
  for (int k = 0; k < NARM; k++) {
    qvel[k] = d->qvel[c->dof[k]];
    bias[k] = d->qfrc_bias[c->dof[k]];
  }

  // pose error: position, then mju_subQuat (current frame) rotated to the world
  const mjtNum* target = d->ctrl;
  const mjtNum* xpos = d->site_xpos + 3 * c->site;
  const mjtNum* xmat = d->site_xmat + 9 * c->site;
  for (int i = 0; i < 3; i++) {
    err[i] = target[c->ctrladr[i]] - xpos[i];
  }
  for (int i = 0; i < 4; i++) {
    tq[i] = target[c->ctrladr[3 + i]];
  }
  if (tq[0] == 0 && tq[1] == 0 && tq[2] == 0 && tq[3] == 0) {
    tq[0] = 1;  // zero quaternion (fresh mjData): identity
  }
  mju_mat2Quat(quat, xmat);
  mju_subQuat(dq, tq, quat);
  mju_mulMatVec3(err + 3, xmat, dq);

  // clip the error
  mjtNum pn = mju_norm3(err), on = mju_norm3(err + 3);
  if (pn > c->max_pos_error) mju_scl3(err, err, c->max_pos_error / pn);
  if (on > c->max_ori_error) mju_scl3(err + 3, err + 3, c->max_ori_error / on);

  // JM = J M^-1 (row r: M^-1 J_r, M symmetric)
  mju_copy(L, M, NARM * NARM);
  mju_cholFactor(L, NARM, mjMINVAL);
  for (int r = 0; r < NTASK; r++) {
    mju_cholSolve(JM + r * NARM, L, J + r * NARM, NARM);
  }

  // A = J M^-1 J^T = Lambda^-1, factorised
  for (int r = 0; r < NTASK; r++) {
    for (int s = 0; s < NTASK; s++) {
      A[r * NTASK + s] = mju_dot(JM + r * NARM, J + s * NARM, NARM);
    }
  }
  mju_cholFactor(A, NTASK, mjMINVAL);

  // F = Lambda (kp e - kd J qdot); tau = J^T F
  for (int r = 0; r < NTASK; r++) {
    v[r] = c->kp[r] * err[r] - c->kd[r] * mju_dot(J + r * NARM, qvel, NARM);
  }
  mju_cholSolve(f, A, v, NTASK);
  mju_mulMatTVec(tau, J, f, NTASK, NARM);

  // null space: tau += N^T M (kp_null (q_rest - q) - kd_null qdot)
  if (c->kp_null > 0) {
    mjtNum tn[NARM], w[NTASK], y[NTASK];
    for (int k = 0; k < NARM; k++) {
      tmp[k] = c->kp_null * (c->rest[k] - d->qpos[c->qposadr[k]]) - c->kd_null * qvel[k];
    }
    mju_mulMatVec(tn, M, tmp, NARM, NARM);
    mju_mulMatVec(w, JM, tn, NTASK, NARM);
    mju_cholSolve(y, A, w, NTASK);
    mju_mulMatTVec(tmp, J, y, NTASK, NARM);
    for (int k = 0; k < NARM; k++) {
      tau[k] += tn[k] - tmp[k];
    }
  }

  // gravity and Coriolis compensation, clip, write the actuator forces
  for (int k = 0; k < NARM; k++) {
    mjtNum t = tau[k] + bias[k];
    if (c->limited) t = mju_clip(t, -c->limit[k], c->limit[k]);
    d->actuator_force[c->outadr[k]] = t / c->gear[k];
  }
}


// ------------------------------------------------------------------------ ownership

// Open addressing, linear probing, backward-shift deletion; an empty slot has d == NULL.
typedef struct {
  const mjData* d;
  int instance;
  OSC* osc;
} Entry;

static pthread_mutex_t g_lock = PTHREAD_MUTEX_INITIALIZER;
static Entry* g_table = NULL;
static size_t g_cap = 0;    // a power of two, or 0
static size_t g_count = 0;

static size_t home(const mjData* d, int instance, size_t cap) {
  uint64_t h = (uint64_t)(uintptr_t)d * 0x9E3779B97F4A7C15ull;
  h ^= (uint64_t)(unsigned)instance * 0xC2B2AE3D27D4EB4Full;
  return (size_t)(h ^ (h >> 31)) & (cap - 1);
}

// Index of the entry (d, instance), or of the empty slot where it would go. Needs g_cap > 0.
static size_t probe(const mjData* d, int instance) {
  size_t i = home(d, instance, g_cap);
  while (g_table[i].d && (g_table[i].d != d || g_table[i].instance != instance)) {
    i = (i + 1) & (g_cap - 1);
  }
  return i;
}

static OSC* table_find(const mjData* d, int instance) {
  if (!g_cap) return NULL;
  return g_table[probe(d, instance)].osc;
}

static int table_grow(void) {
  size_t cap = g_cap ? 2 * g_cap : 16;
  Entry* old = g_table;
  size_t oldcap = g_cap;
  Entry* table = (Entry*)calloc(cap, sizeof(Entry));
  if (!table) return -1;
  g_table = table;
  g_cap = cap;
  for (size_t k = 0; k < oldcap; k++) {
    if (old[k].d) g_table[probe(old[k].d, old[k].instance)] = old[k];
  }
  free(old);
  return 0;
}

// Adds (d, instance) -> c; returns the entry it replaced (to be freed), NULL if none.
static OSC* table_put(const mjData* d, int instance, OSC* c, int* failed) {
  *failed = 0;
  if (2 * (g_count + 1) > g_cap && table_grow()) {
    *failed = 1;
    return NULL;
  }
  size_t i = probe(d, instance);
  OSC* replaced = g_table[i].osc;
  if (!g_table[i].d) g_count++;
  g_table[i].d = d;
  g_table[i].instance = instance;
  g_table[i].osc = c;
  return replaced;
}

// Removes (d, instance); returns its configuration (to be freed), NULL if there was none.
static OSC* table_take(const mjData* d, int instance) {
  if (!g_cap) return NULL;
  size_t i = probe(d, instance);
  OSC* c = g_table[i].osc;
  if (!g_table[i].d) return NULL;
  // backward shift: move up every later entry of the run that may not sit past the hole
  size_t j = i;
  for (;;) {
    j = (j + 1) & (g_cap - 1);
    if (!g_table[j].d) break;
    size_t k = home(g_table[j].d, g_table[j].instance, g_cap);
    int stays = i <= j ? (i < k && k <= j) : (i < k || k <= j);
    if (!stays) {
      g_table[i] = g_table[j];
      i = j;
    }
  }
  g_table[i].d = NULL;
  g_table[i].osc = NULL;
  g_count--;
  return c;
}

// A fresh configuration of the instance, owned by (d, instance); NULL (with a warning) if the
// model breaks the contract or memory runs out.
static OSC* own(const mjModel* m, const mjData* d, int instance) {
  OSC* c = (OSC*)calloc(1, sizeof(OSC));
  if (!c) {
    mju_warning("seqgrasp.osc: out of memory");
    return NULL;
  }
  char err[512];
  if (configure(m, instance, c, err, sizeof(err))) {
    mju_warning("seqgrasp.osc (instance %d): %s", instance, err);
    free(c);
    return NULL;
  }
  int failed;
  pthread_mutex_lock(&g_lock);
  OSC* replaced = table_put(d, instance, c, &failed);
  pthread_mutex_unlock(&g_lock);
  free(replaced);  // an entry left by an mjData at this address that was never destroyed
  if (failed) {
    mju_warning("seqgrasp.osc: out of memory");
    free(c);
    return NULL;
  }
  return c;
}

static OSC* lookup(const mjData* d, int instance) {
  pthread_mutex_lock(&g_lock);
  OSC* c = table_find(d, instance);
  pthread_mutex_unlock(&g_lock);
  return c;
}


// ------------------------------------------------------------------------ callbacks

static int osc_nstate(const mjModel* m, int instance) {
  return 0;
}

static int osc_init(const mjModel* m, mjData* d, int instance) {
  d->plugin_data[instance] = 0;
  return own(m, d, instance) ? 0 : -1;
}

static void osc_destroy(mjData* d, int instance) {
  pthread_mutex_lock(&g_lock);
  OSC* c = table_take(d, instance);
  pthread_mutex_unlock(&g_lock);
  free(c);
  d->plugin_data[instance] = 0;
}

// mj_copyData keeps dest's own (zero) plugin_data; dest already owns a configuration (from
// its init), or gets one here.
static void osc_copy(mjData* dest, const mjModel* m, const mjData* src, int instance) {
  dest->plugin_data[instance] = 0;
  if (!lookup(dest, instance)) own(m, dest, instance);
}

static void osc_reset(const mjModel* m, mjtNum* plugin_state, void* plugin_data, int instance) {
}

static void osc_compute(const mjModel* m, mjData* d, int instance, int capability_bit) {
  if (!(capability_bit & mjPLUGIN_ACTUATOR)) return;
  const OSC* c = lookup(d, instance);
  if (!c) c = own(m, d, instance);  // an mjData that no init saw (e.g. built from raw bytes)
  if (c) compute(m, d, c);
}

// Slot at which the plugin registered, for a pickled model's check (it names plugins by slot).
static int g_slot = -1;

int seqgrasp_osc_slot(void) {
  return g_slot;
}

mjPLUGIN_LIB_INIT(seqgrasp_osc) {
  mjpPlugin plugin;
  mjp_defaultPlugin(&plugin);
  plugin.name = "seqgrasp.osc";
  plugin.capabilityflags |= mjPLUGIN_ACTUATOR;
  plugin.nattribute = NATTRIBUTE;
  plugin.attributes = kAttributes;
  plugin.nstate = osc_nstate;
  plugin.init = osc_init;
  plugin.destroy = osc_destroy;
  plugin.copy = osc_copy;
  plugin.reset = osc_reset;
  plugin.compute = osc_compute;
  g_slot = mjp_registerPlugin(&plugin);
}
