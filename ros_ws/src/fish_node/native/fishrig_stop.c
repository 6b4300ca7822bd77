/* fishrig_stop.c: the deadline of fish_node.stop.StopGuard, in C.
 *
 * A Python thread cannot end a process whose main thread holds the GIL inside a long C call, and
 * that is where a fishrig node sits when it is slow to stop: rclpy keeps the GIL while Fast DDS
 * destroys (or creates) a participant, and Fast DDS 2.14 waits 2 s on each shared-memory port mutex
 * that a SIGKILLed process left locked. So the deadline lives here: the SIGINT/SIGTERM handler (async-
 * signal-safe: a semaphore post) wakes a watcher thread that sleeps `grace` seconds and, unless the
 * program said it finished, writes one line to stderr and calls _exit(code). A second signal exits at
 * once (unless the program handles that itself: a supervisor that must kill its children first). The
 * handler then calls the one it replaced (Python's, which wakes the StopGuard's thread
 * through the wake-up fd), so nothing else changes. Loaded with ctypes; built by scripts/setup into
 * $VIRTUAL_ENV/lib/libfishrig_stop.so.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <pthread.h>
#include <semaphore.h>
#include <signal.h>
#include <stdatomic.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

enum { IDLE = 0, SIGNALLED = 1, FINISHED = 2 };

static sem_t g_wake;
static atomic_int g_state = IDLE;
static atomic_int g_signals = 0;
static atomic_int g_signum = 0;
static atomic_int g_installed = 0;
static double g_grace = 1.5;
static int g_code = 0;
static int g_second_exits = 1;
static char g_name[64] = "fishrig";
static char g_stage[2][96];
static atomic_int g_stage_index = 0;
static struct sigaction g_prev_int, g_prev_term;

static void put(const char *text)
{
    size_t n = strlen(text);
    while (n > 0) {
        ssize_t w = write(2, text, n);
        if (w <= 0) {
            if (w < 0 && errno == EINTR) continue;
            return;
        }
        text += w;
        n -= (size_t)w;
    }
}

static void say_exit(const char *why)
{
    put("[");
    put(g_name);
    put("] still stopping ");
    put(why);
    put(" (");
    put(g_stage[atomic_load(&g_stage_index) & 1]);
    put("); exiting now\n");
    _exit(g_code);
}

static void on_signal(int sig, siginfo_t *info, void *context)
{
    int n = atomic_fetch_add(&g_signals, 1);
    if (atomic_load(&g_state) != FINISHED) {
        if (n == 0) {
            atomic_store(&g_signum, sig);
            atomic_store(&g_state, SIGNALLED);
            sem_post(&g_wake);
        } else if (g_second_exits) {
            say_exit(sig == SIGTERM ? "at a second SIGTERM" : "at a second SIGINT");
        }
    }
    struct sigaction *prev = sig == SIGINT ? &g_prev_int : &g_prev_term;
    if (prev->sa_flags & SA_SIGINFO) {
        if (prev->sa_sigaction != NULL) prev->sa_sigaction(sig, info, context);
    } else if (prev->sa_handler != SIG_DFL && prev->sa_handler != SIG_IGN && prev->sa_handler != NULL) {
        prev->sa_handler(sig);
    }
}

static void *watch(void *unused)
{
    (void)unused;
    sigset_t all;
    sigfillset(&all);
    pthread_sigmask(SIG_BLOCK, &all, NULL);
    while (sem_wait(&g_wake) == -1 && errno == EINTR) {
    }
    struct timespec left;
    left.tv_sec = (time_t)g_grace;
    left.tv_nsec = (long)((g_grace - (double)left.tv_sec) * 1e9);
    while (nanosleep(&left, &left) == -1 && errno == EINTR) {
    }
    if (atomic_load(&g_state) == SIGNALLED) {
        char why[48];
        /* "1.5 s after SIGINT" without printf (the process may be anywhere; keep it simple) */
        int tenths = (int)(g_grace * 10.0 + 0.5);
        char num[16];
        int i = 0;
        int whole = tenths / 10;
        char digits[12];
        int d = 0;
        do { digits[d++] = (char)('0' + whole % 10); whole /= 10; } while (whole > 0 && d < 10);
        while (d > 0) num[i++] = digits[--d];
        if (tenths % 10) { num[i++] = '.'; num[i++] = (char)('0' + tenths % 10); }
        num[i] = '\0';
        strcpy(why, num);
        strcat(why, " s after ");
        strcat(why, atomic_load(&g_signum) == SIGTERM ? "SIGTERM" : "SIGINT");
        say_exit(why);
    }
    return NULL;
}

/* Install the handler for SIGINT and SIGTERM (over whatever is installed: call this after Python's
 * signal.signal) and start the watcher; second_exits: a second signal exits at once. Returns 0, or
 * an errno value. */
int fishrig_stop_install(const char *name, double grace, int code, int second_exits)
{
    if (atomic_exchange(&g_installed, 1)) return 0;
    strncpy(g_name, name, sizeof g_name - 1);
    strcpy(g_stage[0], "starting");
    g_grace = grace > 0 ? grace : 0.0;
    g_code = code;
    g_second_exits = second_exits;
    if (sem_init(&g_wake, 0, 0) != 0) return errno;
    pthread_t thread;
    pthread_attr_t attr;
    pthread_attr_init(&attr);
    pthread_attr_setdetachstate(&attr, PTHREAD_CREATE_DETACHED);
    int err = pthread_create(&thread, &attr, watch, NULL);
    pthread_attr_destroy(&attr);
    if (err != 0) return err;
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_sigaction = on_signal;
    sa.sa_flags = SA_SIGINFO | SA_ONSTACK;
    sigemptyset(&sa.sa_mask);
    if (sigaction(SIGINT, &sa, &g_prev_int) != 0) return errno;
    if (sigaction(SIGTERM, &sa, &g_prev_term) != 0) return errno;
    return 0;
}

/* What the program does now, shown in the exit line. */
void fishrig_stop_stage(const char *what)
{
    int next = (atomic_load(&g_stage_index) + 1) & 1;
    strncpy(g_stage[next], what, sizeof g_stage[next] - 1);
    g_stage[next][sizeof g_stage[next] - 1] = '\0';
    atomic_store(&g_stage_index, next);
}

/* The normal stop is over: no forced exit from now on. */
void fishrig_stop_finished(void)
{
    atomic_store(&g_state, FINISHED);
}

/* Whether the first stop signal has arrived (1) or not (0). */
int fishrig_stop_signalled(void)
{
    return atomic_load(&g_signals) > 0;
}

/* Put back the handlers this one replaced; no forced exit from now on. */
void fishrig_stop_uninstall(void)
{
    atomic_store(&g_state, FINISHED);
    if (atomic_load(&g_installed)) {
        sigaction(SIGINT, &g_prev_int, NULL);
        sigaction(SIGTERM, &g_prev_term, NULL);
    }
}
