/* A client of `rimless serve` in C, with nothing but libc (sockets, stdio, POSIX threads).
 *
 * It replays a recorded walk: it connects, sends the walk's `reset`, then one `step` per control
 * sample with the recorded state, and reads each reply's `u` and `du`.
 *
 *   rimless_client HOST PORT WALK                  one replay, back to back; prints per sample
 *                                                  "u... du..." as C99 hex floats (%a)
 *   rimless_client HOST PORT WALK --pace-us P      the same, one request every P us
 *   rimless_client HOST PORT WALK --clients N --seconds S [--pace-us P]
 *                                                  N clients at once (one thread each, phases
 *                                                  spread over the period), each paced at P us
 *                                                  (default 5000) for S seconds, replaying the
 *                                                  walk over and over; every reply is checked
 *                                                  against the recorded inputs; prints one
 *                                                  JSON line of round-trip statistics
 *
 * WALK is a text file (written by tests/test_c_client.py or benchmarks/bench_server.py):
 *   N_X n  N_U m
 *   RESET {"op":"reset",...}                       the reset request, sent as it is
 *   S t x_1 ... x_n impact u_1 ... u_m du_1 ... du_m   one line per sample, floats in hex
 *
 * States are written with %.17g, which reads back to the same double, so the server sees the
 * recorded state exactly; the reply's numbers are read with strtod (exact for the shortest
 * round-trip form the server writes).  Build: cc -O2 -o rimless_client rimless_client.c -lpthread
 */
#define _GNU_SOURCE
#include <arpa/inet.h>
#include <errno.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#define MAX_LINE 65536
#define MAX_DIM 16

typedef struct {
  double t, x[MAX_DIM], u[MAX_DIM], du[MAX_DIM];
  int impact;
} sample;

static int n_x, n_u, n_samples;
static sample *samples;
static char reset_line[MAX_LINE];
static const char *host, *port;

typedef struct {
  int fd;
  char buf[MAX_LINE];
  size_t len;
} conn;

static double now_s(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static int connect_to(conn *c) {
  struct addrinfo hints, *res, *ai;
  memset(&hints, 0, sizeof hints);
  hints.ai_socktype = SOCK_STREAM;
  if (getaddrinfo(host, port, &hints, &res) != 0) return -1;
  c->fd = -1;
  for (ai = res; ai; ai = ai->ai_next) {
    int fd = socket(ai->ai_family, ai->ai_socktype, ai->ai_protocol);
    if (fd < 0) continue;
    if (connect(fd, ai->ai_addr, ai->ai_addrlen) == 0) { c->fd = fd; break; }
    close(fd);
  }
  freeaddrinfo(res);
  if (c->fd < 0) return -1;
  int one = 1;
  setsockopt(c->fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);  /* no Nagle delay */
  c->len = 0;
  return 0;
}

static int send_all(conn *c, const char *data, size_t n) {
  while (n > 0) {
    ssize_t k = send(c->fd, data, n, MSG_NOSIGNAL);
    if (k < 0) { if (errno == EINTR) continue; return -1; }
    data += k;
    n -= (size_t)k;
  }
  return 0;
}

/* the next line (without its newline) into line; -1 at end of stream or error */
static int read_line(conn *c, char *line, size_t cap) {
  for (;;) {
    char *nl = memchr(c->buf, '\n', c->len);
    if (nl) {
      size_t n = (size_t)(nl - c->buf);
      if (n >= cap) return -1;
      memcpy(line, c->buf, n);
      line[n] = '\0';
      c->len -= n + 1;
      memmove(c->buf, nl + 1, c->len);
      return (int)n;
    }
    if (c->len == sizeof c->buf) return -1;
    ssize_t k = recv(c->fd, c->buf + c->len, sizeof c->buf - c->len, 0);
    if (k < 0 && errno == EINTR) continue;
    if (k <= 0) return -1;
    c->len += (size_t)k;
  }
}

/* the numbers of the list after "key": in a reply; returns how many were read */
static int read_list(const char *reply, const char *key, double *out, int cap) {
  char pat[32];
  snprintf(pat, sizeof pat, "\"%s\":[", key);
  const char *p = strstr(reply, pat);
  if (!p) return -1;
  p += strlen(pat);
  int n = 0;
  while (*p && *p != ']' && n < cap) {
    char *end;
    out[n++] = strtod(p, &end);
    if (end == p) return -1;
    p = end;
    while (*p == ',' || *p == ' ') p++;
  }
  return n;
}

static int request(conn *c, const char *msg, char *reply) {
  if (send_all(c, msg, strlen(msg)) < 0) return -1;
  if (read_line(c, reply, MAX_LINE) < 0) return -1;
  return strstr(reply, "\"ok\":true") ? 0 : -2;
}

static int step_msg(char *out, size_t cap, const sample *s) {
  int n = snprintf(out, cap, "{\"op\":\"step\",\"t\":%.17g,\"state\":[", s->t);
  for (int i = 0; i < n_x; ++i)
    n += snprintf(out + n, cap - (size_t)n, i ? ",%.17g" : "%.17g", s->x[i]);
  n += snprintf(out + n, cap - (size_t)n, "],\"impact\":%s}\n", s->impact ? "true" : "false");
  return n;
}

static int load_walk(const char *path) {
  FILE *f = fopen(path, "r");
  if (!f) return -1;
  static char line[MAX_LINE];
  int cap = 0;
  while (fgets(line, sizeof line, f)) {
    if (!strncmp(line, "N_X ", 4)) {
      if (sscanf(line, "N_X %d N_U %d", &n_x, &n_u) != 2 || n_x > MAX_DIM || n_u > MAX_DIM)
        return -1;
    } else if (!strncmp(line, "RESET ", 6)) {
      snprintf(reset_line, sizeof reset_line, "%s", line + 6);  /* keeps its newline */
    } else if (line[0] == 'S' && line[1] == ' ') {
      if (n_samples == cap) {
        cap = cap ? 2 * cap : 1024;
        samples = realloc(samples, sizeof(sample) * (size_t)cap);
      }
      sample *s = &samples[n_samples];
      char *p = line + 2, *end;
      s->t = strtod(p, &end); p = end;
      for (int i = 0; i < n_x; ++i) { s->x[i] = strtod(p, &end); p = end; }
      s->impact = (int)strtol(p, &end, 10); p = end;
      for (int i = 0; i < n_u; ++i) { s->u[i] = strtod(p, &end); p = end; }
      for (int i = 0; i < n_u; ++i) { s->du[i] = strtod(p, &end); p = end; }
      n_samples++;
    }
  }
  fclose(f);
  return (n_x > 0 && n_samples > 0 && reset_line[0]) ? 0 : -1;
}

static void sleep_until(double t) {
  struct timespec ts;
  ts.tv_sec = (time_t)t;
  ts.tv_nsec = (long)((t - (double)ts.tv_sec) * 1e9);
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR) {
  }
}

/* ---------------------------------------------------------------------------- one replay */
static int replay(double pace_s) {
  conn *c = malloc(sizeof(conn));
  static char msg[MAX_LINE], reply[MAX_LINE];
  if (!c || connect_to(c) < 0) { fprintf(stderr, "cannot connect to %s:%s\n", host, port); return 1; }
  if (request(c, reset_line, reply) != 0) { fprintf(stderr, "reset refused: %s\n", reply); return 1; }
  double due = now_s();
  for (int k = 0; k < n_samples; ++k) {
    double u[MAX_DIM], du[MAX_DIM];
    if (pace_s > 0) { due += pace_s; sleep_until(due); }
    step_msg(msg, sizeof msg, &samples[k]);
    if (request(c, msg, reply) != 0) { fprintf(stderr, "step %d failed: %s\n", k, reply); return 1; }
    if (read_list(reply, "u", u, MAX_DIM) != n_u || read_list(reply, "du", du, MAX_DIM) != n_u) {
      fprintf(stderr, "step %d: bad reply: %s\n", k, reply);
      return 1;
    }
    for (int i = 0; i < n_u; ++i) printf(i ? " %a" : "%a", u[i]);
    for (int i = 0; i < n_u; ++i) printf(" %a", du[i]);
    printf("\n");
  }
  send_all(c, "{\"op\":\"close\"}\n", 15);
  close(c->fd);
  free(c);
  return 0;
}

/* ---------------------------------------------------------------------------- many clients */
typedef struct {
  double phase, pace, seconds;
  double *rtt;
  long n, cap, wrong, failed;
} worker;

/* every client connected and reset before any steps: the soak measures the steady state */
static pthread_barrier_t ready;
static double soak_start;

static void *soak_client(void *arg) {
  worker *w = arg;
  conn *c = malloc(sizeof(conn));
  char *msg = malloc(MAX_LINE), *reply = malloc(MAX_LINE);
  int ok0 = c && msg && reply && connect_to(c) == 0 && request(c, reset_line, reply) == 0;
  if (pthread_barrier_wait(&ready) == PTHREAD_BARRIER_SERIAL_THREAD) soak_start = now_s() + 0.2;
  pthread_barrier_wait(&ready);  /* soak_start is set */
  if (!ok0) {
    w->failed++;
    return NULL;
  }
  sleep_until(soak_start);
  double due = soak_start + w->phase, end = due + w->seconds;
  int k = 0;
  while (due < end) {
    double u[MAX_DIM], du[MAX_DIM];
    if (k == n_samples) {
      if (request(c, reset_line, reply) != 0) { w->failed++; break; }
      k = 0;
    }
    due += w->pace;
    sleep_until(due);
    const sample *s = &samples[k++];
    step_msg(msg, MAX_LINE, s);
    double t0 = now_s();
    if (request(c, msg, reply) != 0) { w->failed++; break; }
    double rtt = now_s() - t0;
    if (w->n == w->cap) {
      w->cap = w->cap ? 2 * w->cap : 16384;
      w->rtt = realloc(w->rtt, sizeof(double) * (size_t)w->cap);
    }
    w->rtt[w->n++] = rtt;
    int ok = read_list(reply, "u", u, MAX_DIM) == n_u && read_list(reply, "du", du, MAX_DIM) == n_u;
    for (int i = 0; ok && i < n_u; ++i) ok = u[i] == s->u[i] && du[i] == s->du[i];
    if (!ok) w->wrong++;
  }
  send_all(c, "{\"op\":\"close\"}\n", 15);
  close(c->fd);
  free(c); free(msg); free(reply);
  return NULL;
}

static int cmp_double(const void *a, const void *b) {
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

static int soak(int clients, double seconds, double pace_s) {
  pthread_t *th = calloc((size_t)clients, sizeof(pthread_t));
  worker *ws = calloc((size_t)clients, sizeof(worker));
  pthread_barrier_init(&ready, NULL, (unsigned)clients);
  for (int i = 0; i < clients; ++i) {
    ws[i].phase = pace_s * i / clients;
    ws[i].pace = pace_s;
    ws[i].seconds = seconds;
    pthread_create(&th[i], NULL, soak_client, &ws[i]);
  }
  long n = 0, wrong = 0, failed = 0;
  for (int i = 0; i < clients; ++i) {
    pthread_join(th[i], NULL);
    n += ws[i].n;
    wrong += ws[i].wrong;
    failed += ws[i].failed;
  }
  double *all = malloc(sizeof(double) * (size_t)(n ? n : 1));
  long m = 0;
  for (int i = 0; i < clients; ++i) {
    memcpy(all + m, ws[i].rtt, sizeof(double) * (size_t)ws[i].n);
    m += ws[i].n;
  }
  qsort(all, (size_t)n, sizeof(double), cmp_double);
  double med = n ? all[n / 2] : 0, p99 = n ? all[(long)(0.99 * (double)(n - 1))] : 0;
  double mx = n ? all[n - 1] : 0;
  printf("{\"clients\":%d,\"seconds\":%g,\"pace_us\":%g,\"requests\":%ld,\"wrong\":%ld,"
         "\"failed\":%ld,\"rtt_us\":{\"median\":%.1f,\"p99\":%.1f,\"max\":%.1f}}\n",
         clients, seconds, pace_s * 1e6, n, wrong, failed, med * 1e6, p99 * 1e6, mx * 1e6);
  return (wrong || failed) ? 1 : 0;
}

int main(int argc, char **argv) {
  if (argc < 4) {
    fprintf(stderr, "usage: %s HOST PORT WALK [--pace-us P] [--clients N --seconds S]\n",
            argv[0]);
    return 2;
  }
  host = argv[1];
  port = argv[2];
  double pace_us = 0, seconds = 10;
  int clients = 0;
  for (int i = 4; i + 1 < argc; i += 2) {
    if (!strcmp(argv[i], "--pace-us")) pace_us = atof(argv[i + 1]);
    else if (!strcmp(argv[i], "--clients")) clients = atoi(argv[i + 1]);
    else if (!strcmp(argv[i], "--seconds")) seconds = atof(argv[i + 1]);
    else { fprintf(stderr, "unknown option %s\n", argv[i]); return 2; }
  }
  if (load_walk(argv[3]) < 0) { fprintf(stderr, "cannot read walk %s\n", argv[3]); return 2; }
  if (clients > 0) return soak(clients, seconds, (pace_us > 0 ? pace_us : 5000) * 1e-6);
  return replay(pace_us * 1e-6);
}
