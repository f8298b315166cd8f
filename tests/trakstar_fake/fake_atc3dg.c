/*
 * A fake ATC3DG library (the 3D Guidance API of NDI/Ascension) for touchrig's tests.
 *
 * It exports the functions of ATC3DG.h that devices/trakstar/atc3dg.py calls, with the
 * header's structures, enums and error words, and checks what a caller passes (sizes,
 * ranges, the data format) the way the API documents it. Measurement cycles are paced in
 * real time at the measurement rate. Sensor s at cycle k (t = k / rate seconds after
 * InitializeBIRDSystem) reads
 *
 *     x = 100 + 10 s + 20 sin(pi t)   y = -50 + 5 s   z = 200 + 0.5 s
 *     a = 30 + s   e = -10   r = 5 sin(pi t)          (mm and degrees)
 *     time = epoch0 + t   quality = (7 k + s) % 1000
 *
 * Hooks prefixed fake_ let a test change the system (attached sensors, a lost connection,
 * an injected error word) and read back what was set.
 *
 * Build: gcc -shared -fPIC -o libATC3DG.so fake_atc3dg.c -lm
 */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

#define ERROR_FLAG 0x80000000u
#define WARNING_FLAG 0x40000000u
#define RCVR_ERROR_SOURCE 0x10000000u

enum { SUCCESS = 0, ILLEGAL_COMMAND_PARAMETER = 6, PARAMETER_OUT_OF_RANGE = 7,
       INCORRECT_PARAMETER_SIZE = 10, INVALID_DEVICE_ID = 16, INCORRECT_RECORD_SIZE = 28,
       SYSTEM_UNINITIALIZED = 47, SENSOR_SATURATED = 54, LOST_CONNECTION = 65 };
enum { SELECT_TRANSMITTER = 0, MEASUREMENT_RATE = 3, MAXIMUM_RANGE = 4, METRIC = 5 };
enum { DATA_FORMAT = 0 };
enum { DOUBLE_POSITION_ANGLES = 12, DOUBLE_POSITION_ANGLES_TIME_Q = 26 };
#define ALL_SENSORS 0xffff
#define N_SENSORS 4
#define NOT_ATTACHED 0x2u
#define SATURATED 0x4u

typedef struct {
    double measurementRate;
    double powerLineFrequency;
    double maximumRange;
    int agcMode;
    int numberBoards;
    int numberSensors;
    int numberTransmitters;
    int transmitterIDRunning;
    int metric;
    unsigned short reportRate;
} SYSTEM_CONFIGURATION;

typedef struct {
    unsigned long serialNumber;
    unsigned short boardNumber;
    unsigned short channelNumber;
    int type;
    int attached;
} SENSOR_CONFIGURATION;

typedef struct {
    double x, y, z, a, e, r, time;
    unsigned short quality;
} DOUBLE_POSITION_ANGLES_TIME_Q_RECORD;

static int initialized, n_attached = 2, lost, metric, transmitter = -1, close_calls, init_calls;
static int formats[N_SENSORS];
static double rate_hz = 80.0, range_in = 36.0, epoch0;
static struct timespec cycle0;
static long long next_k;
static unsigned int injected;

static double now_s(clockid_t c) {
    struct timespec ts;
    clock_gettime(c, &ts);
    return (double)ts.tv_sec + ts.tv_nsec / 1e9;
}

static double since_cycle0(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)(ts.tv_sec - cycle0.tv_sec) + (ts.tv_nsec - cycle0.tv_nsec) / 1e9;
}

static void restart_cycles(void) {
    clock_gettime(CLOCK_MONOTONIC, &cycle0);
    epoch0 = now_s(CLOCK_REALTIME);
    next_k = 0;
}

/* -- test hooks ---------------------------------------------------------------------- */

void fake_reset(void) {
    initialized = 0; n_attached = 2; lost = 0; metric = 0; transmitter = -1;
    close_calls = 0; init_calls = 0; injected = 0; rate_hz = 80.0; range_in = 36.0;
    memset(formats, 0, sizeof formats);
    for (int i = 0; i < N_SENSORS; i++) formats[i] = DOUBLE_POSITION_ANGLES;
}
void fake_set_attached(int n) { n_attached = n; }
void fake_set_lost(int on) { lost = on; }
void fake_inject(unsigned int word) { injected = word; }
int fake_format(int sensor) { return formats[sensor]; }
double fake_rate(void) { return rate_hz; }
double fake_range(void) { return range_in; }
int fake_metric(void) { return metric; }
int fake_transmitter(void) { return transmitter; }
int fake_close_calls(void) { return close_calls; }
int fake_init_calls(void) { return init_calls; }
int fake_initialized(void) { return initialized; }
double fake_epoch0(void) { return epoch0; }

/* -- the API ------------------------------------------------------------------------- */

int InitializeBIRDSystem(void) {
    if (lost) return (int)(ERROR_FLAG | LOST_CONNECTION);
    initialized = 1;
    init_calls++;
    restart_cycles();
    return SUCCESS;
}

int GetBIRDSystemConfiguration(SYSTEM_CONFIGURATION *c) {
    if (!initialized) return (int)(ERROR_FLAG | SYSTEM_UNINITIALIZED);
    memset(c, 0, sizeof *c);
    c->measurementRate = rate_hz;
    c->powerLineFrequency = 60.0;
    c->maximumRange = range_in;
    c->numberBoards = 1;
    c->numberSensors = N_SENSORS;
    c->numberTransmitters = 1;
    c->transmitterIDRunning = transmitter;
    c->metric = metric;
    c->reportRate = 1;
    return SUCCESS;
}

int GetSensorConfiguration(unsigned short id, SENSOR_CONFIGURATION *c) {
    if (!initialized) return (int)(ERROR_FLAG | SYSTEM_UNINITIALIZED);
    if (id >= N_SENSORS) return (int)(ERROR_FLAG | INVALID_DEVICE_ID);
    memset(c, 0, sizeof *c);
    c->attached = id < n_attached;
    c->serialNumber = c->attached ? 2000u + id : 0u;
    c->channelNumber = id;
    return SUCCESS;
}

int SetSystemParameter(int type, void *buf, int size) {
    if (!initialized) return (int)(ERROR_FLAG | SYSTEM_UNINITIALIZED);
    switch (type) {
    case SELECT_TRANSMITTER:
        if (size != (int)sizeof(short)) return (int)(ERROR_FLAG | INCORRECT_PARAMETER_SIZE);
        transmitter = *(short *)buf;
        return SUCCESS;
    case MEASUREMENT_RATE: {
        if (size != (int)sizeof(double)) return (int)(ERROR_FLAG | INCORRECT_PARAMETER_SIZE);
        double r = *(double *)buf;
        if (r < 20.0 || r > 255.0) return (int)(ERROR_FLAG | PARAMETER_OUT_OF_RANGE);
        rate_hz = r;
        restart_cycles();
        return SUCCESS;
    }
    case MAXIMUM_RANGE: {
        if (size != (int)sizeof(double)) return (int)(ERROR_FLAG | INCORRECT_PARAMETER_SIZE);
        double r = *(double *)buf;
        if (r != 36.0 && r != 72.0 && r != 144.0) return (int)(ERROR_FLAG | PARAMETER_OUT_OF_RANGE);
        range_in = r;
        return SUCCESS;
    }
    case METRIC:
        if (size != (int)sizeof(int)) return (int)(ERROR_FLAG | INCORRECT_PARAMETER_SIZE);
        metric = *(int *)buf != 0;
        return SUCCESS;
    default:
        return (int)(ERROR_FLAG | ILLEGAL_COMMAND_PARAMETER);
    }
}

int SetSensorParameter(unsigned short id, int type, void *buf, int size) {
    if (!initialized) return (int)(ERROR_FLAG | SYSTEM_UNINITIALIZED);
    if (id >= N_SENSORS) return (int)(ERROR_FLAG | INVALID_DEVICE_ID);
    if (type != DATA_FORMAT) return (int)(ERROR_FLAG | ILLEGAL_COMMAND_PARAMETER);
    if (size != (int)sizeof(int)) return (int)(ERROR_FLAG | INCORRECT_PARAMETER_SIZE);
    formats[id] = *(int *)buf;
    return SUCCESS;
}

static void fill(DOUBLE_POSITION_ANGLES_TIME_Q_RECORD *rec, int s, long long k) {
    double t = (double)k / rate_hz;
    double mm = metric ? 1.0 : 1.0 / 25.4;
    memset(rec, 0, sizeof *rec);
    rec->x = (100.0 + 10.0 * s + 20.0 * sin(M_PI * t)) * mm;
    rec->y = (-50.0 + 5.0 * s) * mm;
    rec->z = (200.0 + 0.5 * s) * mm;
    rec->a = 30.0 + s;
    rec->e = -10.0;
    rec->r = 5.0 * sin(M_PI * t);
    rec->time = epoch0 + t;
    rec->quality = (unsigned short)((7 * k + s) % 1000);
}

static int records(unsigned short id, void *buf, int size, long long k) {
    int n = id == ALL_SENSORS ? N_SENSORS : 1;
    if (id != ALL_SENSORS && id >= N_SENSORS) return (int)(ERROR_FLAG | INVALID_DEVICE_ID);
    if (size < n * (int)sizeof(DOUBLE_POSITION_ANGLES_TIME_Q_RECORD))
        return (int)(ERROR_FLAG | INCORRECT_RECORD_SIZE);
    DOUBLE_POSITION_ANGLES_TIME_Q_RECORD *rec = buf;
    for (int i = 0; i < n; i++) {
        int s = id == ALL_SENSORS ? i : id;
        if (formats[s] != DOUBLE_POSITION_ANGLES_TIME_Q)
            return (int)(ERROR_FLAG | INCORRECT_RECORD_SIZE);
        fill(&rec[i], s, k);
    }
    unsigned int w = injected;
    injected = 0;
    return (int)w;
}

int GetSynchronousRecord(unsigned short id, void *buf, int size) {
    if (lost) return (int)(ERROR_FLAG | LOST_CONNECTION);
    if (!initialized) return (int)(ERROR_FLAG | SYSTEM_UNINITIALIZED);
    double behind = since_cycle0() * rate_hz - (double)next_k;
    if (behind > 100.0) next_k += (long long)behind;  /* the queue overflowed */
    double due = (double)next_k / rate_hz;
    double wait = due - since_cycle0();
    if (wait > 0) {
        struct timespec ts = {(time_t)wait, (long)((wait - (double)(time_t)wait) * 1e9)};
        nanosleep(&ts, NULL);
    }
    return records(id, buf, size, next_k++);
}

int GetAsynchronousRecord(unsigned short id, void *buf, int size) {
    if (lost) return (int)(ERROR_FLAG | LOST_CONNECTION);
    if (!initialized) return (int)(ERROR_FLAG | SYSTEM_UNINITIALIZED);
    return records(id, buf, size, (long long)floor(since_cycle0() * rate_hz));
}

unsigned long GetSensorStatus(unsigned short id) {
    if (id >= N_SENSORS) return 0x20u; /* NON_EXISTENT */
    return id < n_attached ? 0u : NOT_ATTACHED;
}

int GetErrorText(int code, char *buf, int size, int type) {
    unsigned int w = (unsigned int)code;
    const char *what = "unknown";
    switch (w & 0xffffu) {
    case SUCCESS: what = "no error"; break;
    case ILLEGAL_COMMAND_PARAMETER: what = "illegal PARAMETER_TYPE passed to driver"; break;
    case PARAMETER_OUT_OF_RANGE: what = "PARAMETER_TYPE legal, but PARAMETER out of range"; break;
    case INCORRECT_PARAMETER_SIZE: what = "size of parameter passed is incorrect"; break;
    case INVALID_DEVICE_ID: what = "device ID out of range"; break;
    case INCORRECT_RECORD_SIZE: what = "data record size does not match data format size"; break;
    case SYSTEM_UNINITIALIZED: what = "InitializeBIRDSystem not called yet"; break;
    case SENSOR_SATURATED: what = "Sensor saturated error"; break;
    case LOST_CONNECTION: what = "USB connection has been lost"; break;
    }
    snprintf(buf, (size_t)size, "%s%s: %s", type ? "fake ATC3DG " : "",
             (w & ERROR_FLAG) ? "ERROR" : (w & WARNING_FLAG) ? "WARNING" : "OK", what);
    return SUCCESS;
}

int CloseBIRDSystem(void) {
    close_calls++;
    initialized = 0;
    return SUCCESS;
}
