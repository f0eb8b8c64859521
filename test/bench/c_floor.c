/* The C floor of a 1 kHz driver: the DDS traffic of dsdm_driver through rcl, no control, no
 * Python. The physical limit of this stack (rcl + rmw_fastrtps_cpp on this machine).
 *
 *   c_floor --ns NS [--joints a,b,c] [--duration S] [--rate HZ] [--wait S]
 *
 * Built at bench time by bench/c_floor.py (build(), run(); `python -m bench.c_floor` from test/).
 * It mirrors bench/io_floor.py, the rclpy I/O floor: each period on absolute deadlines
 * (clock_nanosleep(TIMER_ABSTIME) on CLOCK_MONOTONIC, the rule of pacing.DeadlineLoop: next +=
 * period, sleep until next, whole missed periods skipped and counted), for every joint: take the
 * newest raw feedback on <joint>/dsdm/hw/feedback (polled, no wait set: drain the queue with
 * rcl_take_serialized_message), publish one pre-serialised ActuatorEffort on
 * <joint>/dsdm/hw/effort and one pre-serialised State on <joint>/dsdm/state. With no --joints
 * (or an empty list) there is one actuator on the unprefixed topics dsdm/hw/..., as io_floor.
 * QoS as dsdm_driver/qos.py: HW_QOS (reliable, volatile, keep-last 10) for the hw topics,
 * STATE_QOS (reliable, volatile, keep-last 100) for the state.
 *
 * --wait S: before the timed loop, wait up to S seconds until every joint has had a feedback
 * (io_floor waits 30 s; default 0 = start at once, e.g. with no sim). Exit 1 if none came.
 *
 * ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE are read from the environment by rcl (default
 * init options; nothing here overrides them).
 *
 * Prints one JSON line at the end: cycles, cpu_per_cycle_us, cpu_per_joint_cycle_us (process
 * CPU, getrusage(RUSAGE_SELF): every thread, DDS threads included, over the timed loop),
 * late_fraction (start-to-start periods > 1.1 periods), mean_rate_hz, taken (feedback messages
 * taken in the loop, all joints), published (messages published, all joints), and joints,
 * overruns, wall_s. On an rcl error: {"error": "..."} and exit 1. SIGINT/SIGTERM end the loop
 * early (the figures of the cycles run so far, clean shutdown).
 * Exit status: 0 ok, 1 rcl error or no feedback within --wait, 2 bad arguments (usage on stderr).
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <time.h>

#include <rcl/rcl.h>
#include <rcl/error_handling.h>
#include <rcutils/error_handling.h>
#include <rmw/rmw.h>
#include <rmw/serialized_message.h>
#include <rosidl_runtime_c/message_type_support_struct.h>
#include <rosidl_runtime_c/string_functions.h>

#include <dsdm_msgs/msg/actuator_effort.h>
#include <dsdm_msgs/msg/actuator_feedback.h>
#include <dsdm_msgs/msg/state.h>

static const char USAGE[] =
  "usage: c_floor --ns NS [--joints a,b,c] [--duration S] [--rate HZ] [--wait S]\n";

#define HW_DEPTH 10       /* dsdm_driver/qos.py HW_QOS */
#define STATE_DEPTH 100   /* dsdm_driver/qos.py STATE_QOS */
#define NAME_MAX_LEN 512

static volatile sig_atomic_t g_stop = 0;
static void on_signal(int sig) { (void)sig; g_stop = 1; }

static long long now_ns(void)
{
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (long long)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static void sleep_until_ns(long long t)
{
  struct timespec ts;
  ts.tv_sec = (time_t)(t / 1000000000LL);
  ts.tv_nsec = (long)(t % 1000000000LL);
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR && !g_stop) {}
}

static double cpu_s(void)
{
  struct rusage ru;
  getrusage(RUSAGE_SELF, &ru);
  return (double)ru.ru_utime.tv_sec + 1e-6 * (double)ru.ru_utime.tv_usec +
         (double)ru.ru_stime.tv_sec + 1e-6 * (double)ru.ru_stime.tv_usec;
}

static void json_string(const char * s)
{
  putchar('"');
  for (; *s; ++s) {
    unsigned char c = (unsigned char)*s;
    if (c == '"' || c == '\\') { putchar('\\'); putchar(c); }
    else if (c < 0x20) { printf("\\u%04x", c); }
    else { putchar(c); }
  }
  putchar('"');
}

static void print_error(const char * what)
{
  const char * detail = rcl_error_is_set() ? rcl_get_error_string().str : "";
  char buf[2048];
  snprintf(buf, sizeof buf, "%s%s%s", what, *detail ? ": " : "", detail);
  printf("{\"error\": ");
  json_string(buf);
  printf("}\n");
  fflush(stdout);
  rcl_reset_error();
}

static int bad_args(const char * why)
{
  fprintf(stderr, "c_floor: %s\n%s", why, USAGE);
  return 2;
}

static int parse_double(const char * s, double * out)
{
  char * end = NULL;
  errno = 0;
  double v = strtod(s, &end);
  if (errno || end == s || *end != '\0') { return 0; }
  *out = v;
  return 1;
}

typedef struct
{
  rcl_subscription_t feedback;
  rcl_publisher_t effort;
  rcl_publisher_t state;
  int feedback_ok, effort_ok, state_ok;
  long long taken;
} joint_t;

static rmw_qos_profile_t reliable(size_t depth)
{
  rmw_qos_profile_t q = rmw_qos_profile_default;
  q.history = RMW_QOS_POLICY_HISTORY_KEEP_LAST;
  q.depth = depth;
  q.reliability = RMW_QOS_POLICY_RELIABILITY_RELIABLE;
  q.durability = RMW_QOS_POLICY_DURABILITY_VOLATILE;
  return q;
}

/* A reliable publisher on <prefix><sep><name>; 0 (error printed) if rcl refuses it. */
static int init_publisher(rcl_publisher_t * pub, rcl_node_t * node,
                          const rosidl_message_type_support_t * ts, const char * prefix,
                          const char * sep, const char * name, size_t depth)
{
  char topic[NAME_MAX_LEN];
  rcl_publisher_options_t po = rcl_publisher_get_default_options();
  po.qos = reliable(depth);
  snprintf(topic, sizeof topic, "%s%s%s", prefix, sep, name);
  if (rcl_publisher_init(pub, node, ts, topic, &po) != RCL_RET_OK) {
    print_error(topic);
    return 0;
  }
  return 1;
}

/* Drain the subscription (the newest sample ends up in `buf`); return how many were taken,
 * or -1 on an rcl error. */
static long take_latest(const rcl_subscription_t * sub, rcl_serialized_message_t * buf)
{
  rmw_message_info_t info;
  long n = 0;
  for (;;) {
    rcl_ret_t r = rcl_take_serialized_message(sub, buf, &info, NULL);
    if (r == RCL_RET_OK) { ++n; continue; }
    if (r == RCL_RET_SUBSCRIPTION_TAKE_FAILED) { return n; }
    return -1;
  }
}

/* The CDR bytes of a message (rmw_serialize); 1 on success. rmw_serialize belongs to the rmw
 * implementation, which librcl loads (the wheels link rmw_fastrtps_cpp into librcl; a build with
 * rmw_implementation would provide it there): looked up at run time so that this program does
 * not link an implementation of its own. */
typedef rmw_ret_t (*serialize_fn)(const void *, const rosidl_message_type_support_t *,
                                  rmw_serialized_message_t *);
static int serialize(const void * msg, const rosidl_message_type_support_t * ts,
                     rcl_serialized_message_t * out)
{
  serialize_fn fn = (serialize_fn)dlsym(RTLD_DEFAULT, "rmw_serialize");
  if (fn == NULL) {
    RCUTILS_SET_ERROR_MSG("rmw_serialize not found in the loaded rmw implementation");
    return 0;
  }
  return fn(msg, ts, out) == RMW_RET_OK;
}

int main(int argc, char ** argv)
{
  const char * ns = NULL;
  const char * joints_arg = "";
  double duration = 10.0, rate = 1000.0, wait_s = 0.0;

  for (int i = 1; i < argc; ++i) {
    const char * a = argv[i];
    if (!strcmp(a, "-h") || !strcmp(a, "--help")) { fputs(USAGE, stdout); return 0; }
    if (i + 1 >= argc) {
      return bad_args(!strncmp(a, "--", 2) ? "option needs a value" : "unknown argument");
    }
    const char * v = argv[++i];
    if (!strcmp(a, "--ns")) { ns = v; }
    else if (!strcmp(a, "--joints")) { joints_arg = v; }
    else if (!strcmp(a, "--duration")) {
      if (!parse_double(v, &duration) || !(duration > 0.0) || duration > 1e6) {
        return bad_args("--duration: a number of seconds > 0");
      }
    } else if (!strcmp(a, "--rate")) {
      if (!parse_double(v, &rate) || !(rate > 0.0) || rate > 1e6) {
        return bad_args("--rate: a rate in Hz > 0");
      }
    } else if (!strcmp(a, "--wait")) {
      if (!parse_double(v, &wait_s) || !(wait_s >= 0.0) || wait_s > 1e6) {
        return bad_args("--wait: a number of seconds >= 0");
      }
    } else {
      return bad_args("unknown argument");
    }
  }
  if (ns == NULL) { return bad_args("--ns is required"); }

  /* the joint names: "" = one actuator on the unprefixed topics */
  size_t n_joints = 1;
  char ** names = NULL;
  if (*joints_arg) {
    for (const char * p = joints_arg; *p; ++p) { if (*p == ',') { ++n_joints; } }
    names = calloc(n_joints, sizeof *names);
    char * copy = strdup(joints_arg);
    if (!names || !copy) { fprintf(stderr, "c_floor: out of memory\n"); return 1; }
    size_t k = 0;
    char * save = copy;
    for (char * tok = copy;; ++save) {
      if (*save == ',' || *save == '\0') {
        int last = *save == '\0';
        *save = '\0';
        if (!*tok || strlen(tok) >= NAME_MAX_LEN / 2) {
          free(copy); free(names);
          return bad_args("--joints: comma-separated non-empty names");
        }
        names[k++] = tok;
        tok = save + 1;
        if (last) { break; }
      }
    }
    /* names[] point into copy, which lives until exit */
  }

  signal(SIGINT, on_signal);
  signal(SIGTERM, on_signal);

  int rc = 1;
  rcl_allocator_t alloc = rcl_get_default_allocator();
  rcl_init_options_t init_options = rcl_get_zero_initialized_init_options();
  rcl_context_t context = rcl_get_zero_initialized_context();
  rcl_node_t node = rcl_get_zero_initialized_node();
  rcl_serialized_message_t effort_cdr = rmw_get_zero_initialized_serialized_message();
  rcl_serialized_message_t state_cdr = rmw_get_zero_initialized_serialized_message();
  rcl_serialized_message_t take_buf = rmw_get_zero_initialized_serialized_message();
  int init_options_ok = 0, context_ok = 0, node_ok = 0;
  int effort_cdr_ok = 0, state_cdr_ok = 0, take_buf_ok = 0;
  joint_t * joints = calloc(n_joints, sizeof *joints);
  if (!joints) { print_error("out of memory"); return 1; }

  const rosidl_message_type_support_t * ts_feedback =
    ROSIDL_GET_MSG_TYPE_SUPPORT(dsdm_msgs, msg, ActuatorFeedback);
  const rosidl_message_type_support_t * ts_effort =
    ROSIDL_GET_MSG_TYPE_SUPPORT(dsdm_msgs, msg, ActuatorEffort);
  const rosidl_message_type_support_t * ts_state =
    ROSIDL_GET_MSG_TYPE_SUPPORT(dsdm_msgs, msg, State);

  if (rcl_init_options_init(&init_options, alloc) != RCL_RET_OK) {
    print_error("rcl_init_options_init"); goto done;
  }
  init_options_ok = 1;
  if (rcl_init(0, NULL, &init_options, &context) != RCL_RET_OK) {
    print_error("rcl_init"); goto done;
  }
  context_ok = 1;
  rcl_node_options_t node_options = rcl_node_get_default_options();
  node_options.enable_rosout = false;
  if (rcl_node_init(&node, "c_floor", ns, &context, &node_options) != RCL_RET_OK) {
    print_error("rcl_node_init"); goto done;
  }
  node_ok = 1;

  /* the 1 kHz messages, serialised once (io_floor: ActuatorEffort(torque_enabled=True,
   * brake_requested=True), State(fault='')) */
  if (rmw_serialized_message_init(&effort_cdr, 256, &alloc) != RMW_RET_OK) {
    print_error("rmw_serialized_message_init"); goto done;
  }
  effort_cdr_ok = 1;
  if (rmw_serialized_message_init(&state_cdr, 512, &alloc) != RMW_RET_OK) {
    print_error("rmw_serialized_message_init"); goto done;
  }
  state_cdr_ok = 1;
  if (rmw_serialized_message_init(&take_buf, 512, &alloc) != RMW_RET_OK) {
    print_error("rmw_serialized_message_init"); goto done;
  }
  take_buf_ok = 1;
  {
    dsdm_msgs__msg__ActuatorEffort effort;
    dsdm_msgs__msg__State state;
    if (!dsdm_msgs__msg__ActuatorEffort__init(&effort)) { print_error("effort init"); goto done; }
    effort.torque_enabled = true;
    effort.brake_requested = true;
    int ok = serialize(&effort, ts_effort, &effort_cdr);
    dsdm_msgs__msg__ActuatorEffort__fini(&effort);
    if (!ok) { print_error("rmw_serialize(ActuatorEffort)"); goto done; }
    if (!dsdm_msgs__msg__State__init(&state)) { print_error("state init"); goto done; }
    ok = serialize(&state, ts_state, &state_cdr);
    dsdm_msgs__msg__State__fini(&state);
    if (!ok) { print_error("rmw_serialize(State)"); goto done; }
  }

  for (size_t j = 0; j < n_joints; ++j) {
    char topic[NAME_MAX_LEN];
    const char * prefix = names ? names[j] : "";
    const char * sep = names ? "/" : "";
    joint_t * jt = &joints[j];
    jt->feedback = rcl_get_zero_initialized_subscription();
    jt->effort = rcl_get_zero_initialized_publisher();
    jt->state = rcl_get_zero_initialized_publisher();

    rcl_subscription_options_t so = rcl_subscription_get_default_options();
    so.qos = reliable(HW_DEPTH);
    snprintf(topic, sizeof topic, "%s%sdsdm/hw/feedback", prefix, sep);
    if (rcl_subscription_init(&jt->feedback, &node, ts_feedback, topic, &so) != RCL_RET_OK) {
      print_error(topic); goto done;
    }
    jt->feedback_ok = 1;

    if (!init_publisher(&jt->effort, &node, ts_effort, prefix, sep, "dsdm/hw/effort",
                        HW_DEPTH)) {
      goto done;
    }
    jt->effort_ok = 1;
    if (!init_publisher(&jt->state, &node, ts_state, prefix, sep, "dsdm/state", STATE_DEPTH)) {
      goto done;
    }
    jt->state_ok = 1;
  }

  /* wait for the sim (every joint heard once), draining what came */
  if (wait_s > 0.0) {
    long long until = now_ns() + (long long)(wait_s * 1e9);
    size_t heard = 0;
    char * got = calloc(n_joints, 1);
    if (!got) { print_error("out of memory"); goto done; }
    while (heard < n_joints && !g_stop) {
      for (size_t j = 0; j < n_joints; ++j) {
        long n = take_latest(&joints[j].feedback, &take_buf);
        if (n < 0) { free(got); print_error("rcl_take_serialized_message"); goto done; }
        if (n > 0 && !got[j]) { got[j] = 1; ++heard; }
      }
      if (heard == n_joints) { break; }
      if (now_ns() > until) {
        free(got);
        printf("{\"error\": \"no feedback\"}\n");
        fflush(stdout);
        goto done;
      }
      struct timespec ts = {0, 10 * 1000 * 1000};
      nanosleep(&ts, NULL);
    }
    free(got);
  }

  {
    const long long period = (long long)(1e9 / rate + 0.5);
    const long long late_ns = (long long)(1.1e9 / rate);
    long long cycles = 0, periods = 0, late = 0, overruns = 0, published = 0, taken = 0;
    const double c0 = cpu_s();
    const long long t0 = now_ns();
    const long long dur_ns = (long long)(duration * 1e9);
    long long next = t0 + period, prev_start = 0;
    while (now_ns() - t0 < dur_ns && !g_stop) {
      /* pacing.DeadlineLoop.wait() */
      long long now = now_ns();
      if (now > next) {
        long long k = (now - next) / period;
        next += k * period;
        overruns += k;
      } else {
        sleep_until_ns(next);
      }
      long long start = now_ns();
      if (prev_start) {
        ++periods;
        if (start - prev_start > late_ns) { ++late; }
      }
      prev_start = start;
      next += period;

      for (size_t j = 0; j < n_joints; ++j) {
        joint_t * jt = &joints[j];
        long n = take_latest(&jt->feedback, &take_buf);
        if (n < 0) { print_error("rcl_take_serialized_message"); goto done; }
        jt->taken += n;
        taken += n;
        if (rcl_publish_serialized_message(&jt->effort, &effort_cdr, NULL) != RCL_RET_OK) {
          print_error("rcl_publish_serialized_message(effort)"); goto done;
        }
        if (rcl_publish_serialized_message(&jt->state, &state_cdr, NULL) != RCL_RET_OK) {
          print_error("rcl_publish_serialized_message(state)"); goto done;
        }
        published += 2;
      }
      ++cycles;
    }
    const double c1 = cpu_s();
    const long long t1 = now_ns();
    const double wall = (double)(t1 - t0) * 1e-9;
    const double cpu_us = cycles ? 1e6 * (c1 - c0) / (double)cycles : 0.0;
    printf("{\"cycles\": %lld, \"cpu_per_cycle_us\": %.3f, \"cpu_per_joint_cycle_us\": %.3f, "
           "\"late_fraction\": %.6f, \"mean_rate_hz\": %.3f, \"taken\": %lld, "
           "\"published\": %lld, \"joints\": %zu, \"overruns\": %lld, \"wall_s\": %.6f, "
           "\"effort_bytes\": %zu, \"state_bytes\": %zu}\n",
           cycles, cpu_us, cpu_us / (double)n_joints,
           periods ? (double)late / (double)periods : 0.0,
           wall > 0 ? (double)cycles / wall : 0.0, taken, published, n_joints, overruns, wall,
           effort_cdr.buffer_length, state_cdr.buffer_length);
    fflush(stdout);
    rc = 0;
  }

done:
  for (size_t j = 0; j < n_joints; ++j) {
    joint_t * jt = &joints[j];
    if (jt->state_ok && rcl_publisher_fini(&jt->state, &node) != RCL_RET_OK) {
      rcl_reset_error(); rc = rc ? rc : 1;
    }
    if (jt->effort_ok && rcl_publisher_fini(&jt->effort, &node) != RCL_RET_OK) {
      rcl_reset_error(); rc = rc ? rc : 1;
    }
    if (jt->feedback_ok && rcl_subscription_fini(&jt->feedback, &node) != RCL_RET_OK) {
      rcl_reset_error(); rc = rc ? rc : 1;
    }
  }
  free(joints);
  rcutils_ret_t fr = RCUTILS_RET_OK;
  if (take_buf_ok) { fr |= rmw_serialized_message_fini(&take_buf); }
  if (state_cdr_ok) { fr |= rmw_serialized_message_fini(&state_cdr); }
  if (effort_cdr_ok) { fr |= rmw_serialized_message_fini(&effort_cdr); }
  if (fr != RCUTILS_RET_OK) { rcutils_reset_error(); rc = rc ? rc : 1; }
  if (node_ok && rcl_node_fini(&node) != RCL_RET_OK) { rcl_reset_error(); rc = rc ? rc : 1; }
  if (context_ok) {
    if (rcl_shutdown(&context) != RCL_RET_OK) { rcl_reset_error(); rc = rc ? rc : 1; }
    if (rcl_context_fini(&context) != RCL_RET_OK) { rcl_reset_error(); rc = rc ? rc : 1; }
  }
  if (init_options_ok && rcl_init_options_fini(&init_options) != RCL_RET_OK) {
    rcl_reset_error(); rc = rc ? rc : 1;
  }
  if (names) { free(names[0]); free(names); }
  return rc;
}
