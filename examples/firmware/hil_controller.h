/*
 * hil_controller.h - the C ABI of a suspension controller run by the hil-suspension ECU.
 *
 * The ECU (ecu/core.py) decodes the sensor frames, runs its Kalman estimator and then,
 * once per control period (the DBC cycle time of SENS_FRONT, 1 ms), calls the control
 * step.  Compiled as a shared library exporting the functions below, a controller
 * written against this header replaces the Python control law:
 *
 *     hil run --law firmware:examples/firmware/build/libgroundhook_skyhook.so --gain c_sky=2500
 *
 * The loader is ecu/firmware.py (ctypes).  Its Structures mirror this file field by
 * field; tests/test_firmware.py compiles a program against this header and checks every
 * size and offset.  Change a struct and you must bump HIL_CTRL_ABI_VERSION.
 *
 * Calling contract (what the ECU guarantees):
 *   - hil_ctrl_abi_version() first; a library whose version differs is refused.
 *   - hil_ctrl_init() once before the first step.  params and everything it points to
 *     are valid only during the call: copy what you keep.  Non-zero = refused; the ECU
 *     does not start (one "error: ..." line naming the code and hil_ctrl_last_error()).
 *   - hil_ctrl_step() once per control period, from one thread, never re-entered, and
 *     only while the ECU is ACTIVE (its supervision commands zero force otherwise).
 *     The caller fills out->force[] with NaN and out->status with 0 before each call:
 *     a corner left unwritten is a fault.  Do not block, sleep or allocate in it.
 *   - A non-zero return of hil_ctrl_step(), or a non-finite force, is a fault of
 *     that cycle: the ECU commands zero force on every corner for the cycle, sets
 *     FaultFlag.ESTIMATOR_DIVERGENCE in its fault flags for the cycle (on ECU_STATUS when
 *     a status frame falls in it), counts it ("step_faults" in the run report, with the
 *     first code and message) and calls the step again next cycle.
 *   - Each loaded law gets its own copy of the library, so static variables are
 *     per law instance (as on an ECU of its own); no hil_ctrl_* function is called
 *     from two threads at once.
 *
 * Units are SI; corner i is 0 = front, 1 = rear on the half car.  A positive force
 * pushes the body up and the wheel down (the actuator sits between body and wheel).
 */
#ifndef HIL_CONTROLLER_H
#define HIL_CONTROLLER_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#if defined(_WIN32)
#define HIL_CTRL_API __declspec(dllexport)
#elif defined(__GNUC__)
#define HIL_CTRL_API __attribute__((visibility("default")))
#else
#define HIL_CTRL_API
#endif

/** Version of this ABI (structs, functions, calling contract). */
#define HIL_CTRL_ABI_VERSION 1u

/** Room for corners in every per-corner array; n_corners says how many are used. */
#define HIL_CTRL_MAX_CORNERS 4

/* Return codes: 0 = OK, negative = the ABI's own, positive = the firmware's own. */
#define HIL_CTRL_OK 0
#define HIL_CTRL_E_ABI (-1)           /* abi_version or n_corners not supported */
#define HIL_CTRL_E_UNKNOWN_PARAM (-2) /* init: a parameter name the firmware does not know */
#define HIL_CTRL_E_BAD_VALUE (-3)     /* init: a parameter value out of its range */
#define HIL_CTRL_E_NOT_INIT (-4)      /* step before a successful init */
#define HIL_CTRL_E_INPUT (-5)         /* step: inputs not usable (non-finite, wrong n_corners) */

/* ECU operating mode, the values of ECU_STATUS.ECU_MODE in dbc/suspension.dbc. */
#define HIL_MODE_INIT 0u
#define HIL_MODE_ACTIVE 1u
#define HIL_MODE_PASSIVE_FALLBACK 2u
#define HIL_MODE_FAULT 3u

/* Bits of hil_ctrl_outputs.status: firmware diagnostics, not faults (reported, not acted on). */
#define HIL_CTRL_STATUS_CLIPPED 0x1u   /* semi-active: a demand a damper cannot give was set to 0 */
#define HIL_CTRL_STATUS_SATURATED 0x2u /* a demand was limited to +-f_max */

/** One named calibration value (a gain, a limit, a switch as 0/1). */
typedef struct {
    const char *name; /* NUL-terminated, e.g. "c_sky" */
    double value;
} hil_ctrl_param;

/** What hil_ctrl_init() gets: the ABI and loop configuration, and the calibration table. */
typedef struct {
    uint32_t abi_version;         /* HIL_CTRL_ABI_VERSION of the caller */
    uint32_t n_corners;           /* corners per step, 1..HIL_CTRL_MAX_CORNERS (2: half car) */
    double dt;                    /* control period, s */
    uint32_t n_params;            /* entries in params[] */
    uint32_t reserved;            /* 0 */
    const hil_ctrl_param *params; /* the user's --gain NAME=VALUE pairs, in the order given */
} hil_ctrl_params;

/** What hil_ctrl_step() gets each control period. */
typedef struct {
    uint32_t abi_version;  /* HIL_CTRL_ABI_VERSION */
    uint32_t n_corners;    /* as given to init */
    uint64_t cycle;        /* control cycle number, 0 at the first step after init */
    double t;              /* s, cycle * dt */
    double dt;             /* control period, s */
    uint32_t mode;         /* HIL_MODE_*: the ECU's mode (ACTIVE whenever the step is called) */
    uint32_t fresh;        /* 1: body_accel/wheel_accel hold this cycle's decoded sensor set;
                              0: no such set was given (the arrays hold NaN) */
    /* the ECU's state estimate (Kalman filter), m/s */
    double body_vel[HIL_CTRL_MAX_CORNERS];       /* absolute vertical velocity of the body corner, zs' */
    double wheel_vel[HIL_CTRL_MAX_CORNERS];      /* absolute vertical velocity of the wheel, zu' */
    double tire_defl_rate[HIL_CTRL_MAX_CORNERS]; /* rate of the tyre deflection zu - zr, zu' - zr' */
    /* the decoded accelerometer signals of this cycle (SENS_FRONT / SENS_REAR), m/s^2 */
    double body_accel[HIL_CTRL_MAX_CORNERS];
    double wheel_accel[HIL_CTRL_MAX_CORNERS];
} hil_ctrl_inputs;

/** What hil_ctrl_step() writes. */
typedef struct {
    double force[HIL_CTRL_MAX_CORNERS]; /* actuator force demand per corner, N */
    uint32_t status;                    /* HIL_CTRL_STATUS_* bits (or the firmware's own), 0 = nothing to say */
    uint32_t reserved;                  /* 0 */
} hil_ctrl_outputs;

/** Structs for hil_ctrl_struct_size(). */
#define HIL_CTRL_STRUCT_PARAM 0u
#define HIL_CTRL_STRUCT_PARAMS 1u
#define HIL_CTRL_STRUCT_INPUTS 2u
#define HIL_CTRL_STRUCT_OUTPUTS 3u

/* ---- required ---------------------------------------------------------------------------- */

/** HIL_CTRL_ABI_VERSION the library was built with. */
HIL_CTRL_API uint32_t hil_ctrl_abi_version(void);

/** Validate and take the calibration; (re)start the controller at cycle 0. 0 = OK. */
HIL_CTRL_API int hil_ctrl_init(const hil_ctrl_params *params);

/** One control step: inputs in, forces out. 0 = OK, anything else is a fault of this cycle. */
HIL_CTRL_API int hil_ctrl_step(const hil_ctrl_inputs *in, hil_ctrl_outputs *out);

/* ---- optional (the loader uses them when exported) ----------------------------------------- */

/** One line saying why the last call returned non-zero ("" if it did not). */
HIL_CTRL_API const char *hil_ctrl_last_error(void);

/** sizeof of a struct as this library was compiled (HIL_CTRL_STRUCT_*), 0 for an unknown one;
 *  the loader refuses a library whose sizes differ from its own. */
HIL_CTRL_API size_t hil_ctrl_struct_size(uint32_t which);

#ifdef __cplusplus
}
#endif

#endif /* HIL_CONTROLLER_H */
