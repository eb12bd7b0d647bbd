/*
 * groundhook_skyhook.c - sky-hook / ground-hook / hybrid suspension controller against
 * hil_controller.h, the same laws as ecu/laws.py in the same floating-point order, so its
 * commands equal the built-in Python laws' bit for bit (built with -ffp-contract=off).
 *
 * Calibration (hil_ctrl_param names; all optional):
 *   mode         0 sky-hook       F = -c_sky zs'
 *                1 ground-hook    F = +c_grd zu'            (absolute)
 *                2 hybrid         F = alpha (-c_sky zs') + (1 - alpha) (c_grd zu')   (default)
 *                3 ground-hook    F = +c_grd (zu' - zr')    (road-relative, paper eq. 18)
 *   c_sky        N s/m, >= 0, default 2500
 *   c_grd        N s/m, >= 0, default 5000
 *   alpha        0..1, default 0.5 (hybrid only)
 *   semi_active  0/1: keep only forces a damper can give, F (zs' - zu') <= 0, else 0
 *   f_max        N, > 0: saturate at +-f_max (default: no limit)
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "hil_controller.h"

typedef struct {
    int ready;
    uint32_t n_corners;
    double g_body, g_wheel, g_tire; /* F = g_body zs' + g_wheel zu' + g_tire (zu' - zr') */
    int semi_active;
    double f_max; /* INFINITY: no limit */
} controller;

static controller ctl;
static char last_error[160];

static int fail(int code, const char *what, const char *name, double value)
{
    snprintf(last_error, sizeof last_error, "%s %s = %.17g", what, name, value);
    return code;
}

uint32_t hil_ctrl_abi_version(void) { return HIL_CTRL_ABI_VERSION; }

const char *hil_ctrl_last_error(void) { return last_error; }

size_t hil_ctrl_struct_size(uint32_t which)
{
    switch (which) {
    case HIL_CTRL_STRUCT_PARAM: return sizeof(hil_ctrl_param);
    case HIL_CTRL_STRUCT_PARAMS: return sizeof(hil_ctrl_params);
    case HIL_CTRL_STRUCT_INPUTS: return sizeof(hil_ctrl_inputs);
    case HIL_CTRL_STRUCT_OUTPUTS: return sizeof(hil_ctrl_outputs);
    default: return 0;
    }
}

int hil_ctrl_init(const hil_ctrl_params *p)
{
    double mode = 2.0, c_sky = 2500.0, c_grd = 5000.0, alpha = 0.5, semi = 0.0, f_max = INFINITY;
    uint32_t i;

    ctl.ready = 0;
    last_error[0] = '\0';
    if (p == NULL || p->abi_version != HIL_CTRL_ABI_VERSION) {
        snprintf(last_error, sizeof last_error, "caller ABI version %u, firmware speaks %u",
                 p ? p->abi_version : 0u, HIL_CTRL_ABI_VERSION);
        return HIL_CTRL_E_ABI;
    }
    if (p->n_corners < 1 || p->n_corners > HIL_CTRL_MAX_CORNERS)
        return fail(HIL_CTRL_E_ABI, "unsupported", "n_corners", p->n_corners);
    for (i = 0; i < p->n_params; ++i) {
        const char *name = p->params[i].name;
        double v = p->params[i].value;
        if (strcmp(name, "mode") == 0) {
            if (!(v == 0.0 || v == 1.0 || v == 2.0 || v == 3.0))
                return fail(HIL_CTRL_E_BAD_VALUE, "mode must be 0, 1, 2 or 3, got", name, v);
            mode = v;
        } else if (strcmp(name, "c_sky") == 0) {
            if (!(isfinite(v) && v >= 0.0))
                return fail(HIL_CTRL_E_BAD_VALUE, "gain must be finite and >= 0 N s/m, got", name, v);
            c_sky = v;
        } else if (strcmp(name, "c_grd") == 0) {
            if (!(isfinite(v) && v >= 0.0))
                return fail(HIL_CTRL_E_BAD_VALUE, "gain must be finite and >= 0 N s/m, got", name, v);
            c_grd = v;
        } else if (strcmp(name, "alpha") == 0) {
            if (!(v >= 0.0 && v <= 1.0))
                return fail(HIL_CTRL_E_BAD_VALUE, "must be in [0, 1], got", name, v);
            alpha = v;
        } else if (strcmp(name, "semi_active") == 0) {
            if (!(v == 0.0 || v == 1.0))
                return fail(HIL_CTRL_E_BAD_VALUE, "must be 0 or 1, got", name, v);
            semi = v;
        } else if (strcmp(name, "f_max") == 0) {
            if (!(v > 0.0))
                return fail(HIL_CTRL_E_BAD_VALUE, "must be > 0 N, got", name, v);
            f_max = v;
        } else {
            snprintf(last_error, sizeof last_error,
                     "unknown parameter '%s'; choose from alpha, c_grd, c_sky, f_max, mode, semi_active", name);
            return HIL_CTRL_E_UNKNOWN_PARAM;
        }
    }
    /* the gains exactly as ecu.laws computes them */
    if (mode == 0.0) {
        ctl.g_body = -c_sky; ctl.g_wheel = 0.0; ctl.g_tire = 0.0;
    } else if (mode == 1.0) {
        ctl.g_body = 0.0; ctl.g_wheel = c_grd; ctl.g_tire = 0.0;
    } else if (mode == 2.0) {
        ctl.g_body = -alpha * c_sky; ctl.g_wheel = (1.0 - alpha) * c_grd; ctl.g_tire = 0.0;
    } else {
        ctl.g_body = 0.0; ctl.g_wheel = 0.0; ctl.g_tire = c_grd;
    }
    ctl.semi_active = semi != 0.0;
    ctl.f_max = f_max;
    ctl.n_corners = p->n_corners;
    ctl.ready = 1;
    return HIL_CTRL_OK;
}

int hil_ctrl_step(const hil_ctrl_inputs *in, hil_ctrl_outputs *out)
{
    uint32_t i;

    if (!ctl.ready) {
        snprintf(last_error, sizeof last_error, "step before a successful init");
        return HIL_CTRL_E_NOT_INIT;
    }
    if (in->n_corners != ctl.n_corners)
        return fail(HIL_CTRL_E_INPUT, "init had another", "n_corners", in->n_corners);
    for (i = 0; i < ctl.n_corners; ++i) {
        double zs = in->body_vel[i], zu = in->wheel_vel[i], tr = in->tire_defl_rate[i];
        double f;
        if (!(isfinite(zs) && isfinite(zu) && isfinite(tr)))
            return fail(HIL_CTRL_E_INPUT, "non-finite estimate at corner", "i", i);
        f = ctl.g_body * zs + ctl.g_wheel * zu + ctl.g_tire * tr;
        if (ctl.semi_active && !(f * (zs - zu) <= 0.0)) {
            f = 0.0; /* a damper cannot push in the direction of the relative motion */
            out->status |= HIL_CTRL_STATUS_CLIPPED;
        }
        if (f > ctl.f_max) {
            f = ctl.f_max;
            out->status |= HIL_CTRL_STATUS_SATURATED;
        } else if (f < -ctl.f_max) {
            f = -ctl.f_max;
            out->status |= HIL_CTRL_STATUS_SATURATED;
        }
        out->force[i] = f;
    }
    return HIL_CTRL_OK;
}
