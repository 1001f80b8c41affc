"""cffi builder of ``firmware_c._fwc`` (API mode): the C firmware and the host driver.

``setup.py`` names it in ``cffi_modules``; ``pip install .`` compiles it with the
machine's C compiler.  The declarations below are what the binding
(:mod:`firmware_c.binding`) touches; ``...`` leaves the rest of each struct to the
compiler, so its layout always comes from the headers.
"""

from __future__ import annotations

import sys
from pathlib import Path

from cffi import FFI

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import firmware_c  # noqa: E402

CDEF = """
#define FW_CAL_SIZE ...
#define FW_PARAM_COUNT ...
#define FW_NVM_IMAGE_SIZE ...
#define FW_NVM_LAYOUT_ID ...
#define FW_CAL_STATUS_SIZE ...
#define FW_LILC_N_MAX ...
#define FW_HOST_FRAME_BYTES ...
#define FW_HOST_TX_MAX ...
#define FW_XCP_MAX_CTO ...
#define FW_MEAS_SIZE ...
#define FW_MEAS_BASE_ADDR ...
#define FW_MEAS_STATUS_ADDR ...
#define FW_DAQ_EVENT_DTO_LIMIT ...
#define FW_DAQ_POOL_BYTES ...
#define FW_DAQ_EVENT_CONTROL ...
#define FW_DAQ_EVENT_TIMING ...
#define FW_REJ_COUNT ...

typedef struct { ...; } fw_params_t;
typedef struct { uint8_t rule; uint8_t param; } fw_rejection_t;

typedef struct {
    bool has_pending; uint8_t faults; uint8_t state; fw_rejection_t last;
    uint16_t applied; uint16_t requests; bool store_requested; uint8_t store_state;
    uint8_t stores; ...;
} fw_cal_t;

typedef struct { uint8_t len; uint8_t data[8]; } fw_daq_dto_t;
typedef struct { uint16_t list_count; uint16_t odt_count; uint16_t entry_count; ...; } fw_daq_t;

typedef struct {
    bool connected; uint8_t protection; uint32_t mta; uint8_t xcp_page; uint32_t seed_state;
    uint32_t connects_refused; bool daq_on; fw_daq_t daq; ...;
} fw_xcp_t;

typedef struct { int32_t u_uv; int32_t e_prev_um; ...; } fw_ilc58_t;
typedef struct {
    int64_t i_q32; int32_t d_uv; int32_t e_prev_um; bool primed; int32_t p_uv; int32_t i_uv;
    ...;
} fw_pid_t;
typedef struct { int64_t bump_q8; int32_t pending_uv; bool armed; } fw_transfer_t;
typedef struct { int32_t e_prev_um; fw_transfer_t transfer; ...; } fw_it2_t;
typedef struct {
    int64_t ehat_q16; int32_t u_prev_uv; bool primed; fw_transfer_t transfer; ...;
} fw_tso_t;
typedef struct {
    fw_ilc58_t fb_ilc; fw_pid_t fb_pid; int16_t fb_select; int32_t n; int32_t sat_max;
    int32_t uff[1000]; int32_t ebuf[1000]; int32_t idx; bool cur_valid; int32_t sat_count;
    int32_t ff_uv; uint32_t trials; uint32_t updates; uint32_t frozen; bool update_due;
    bool dc_ok; ...;
} fw_lilc_t;

#define FW_E2E_ACCEPT_MAX ...
#define FW_E2E_ACCEPTED ...
typedef struct {
    uint8_t sync; int8_t ref; uint8_t since; uint8_t n_accepted; uint8_t accepted[3][8]; ...;
} fw_e2e_rx_t;

typedef struct {
    fw_params_t params; fw_ilc58_t ilc; fw_pid_t pid; fw_lilc_t lilc; fw_it2_t it2; fw_tso_t tso;
    uint8_t state; uint8_t active_controller; uint32_t rejections[5]; uint8_t rejected_total;
    uint8_t timeout_count; uint8_t overrun_count; uint32_t ignored_frames; uint32_t tx_failures;
    uint32_t ticks; uint8_t fault_flags; uint8_t fb_age; uint8_t sp_age; int32_t pos_um;
    int32_t sp_um; uint8_t enable; uint8_t select; uint32_t valid_run; bool enable_seen_low;
    int16_t u_mv; int32_t u_uv; int32_t e_um; uint8_t valve_timeout; uint8_t exc_age;
    int32_t exc_uv; uint8_t exc_applied; bool timing_on; uint32_t timing_reports; ...;
} fw_node_t;

typedef struct { ...; } fw_can_driver_t;
typedef struct {
    uint32_t tx_count; uint8_t tx[...]; fw_can_driver_t driver; ...;
} fw_host_driver_t;

typedef struct {
    fw_params_t params; uint8_t fault_flags; uint8_t reason; fw_rejection_t rejection;
} fw_nvm_load_t;

void fw_params_unpack(fw_params_t *p, const uint8_t *img);
void fw_params_pack(uint8_t *img, const fw_params_t *p);
int fw_params_range_error(const fw_params_t *p);

fw_rejection_t fw_cal_validate(const fw_params_t *values);
fw_rejection_t fw_cal_init(fw_cal_t *cal, const fw_params_t *active, uint8_t fault_flags);
bool fw_cal_take_commit(fw_cal_t *cal, fw_params_t *out);
uint8_t fw_cal_fault_flags(fw_cal_t *cal);
void fw_cal_active(fw_cal_t *cal, fw_params_t *out);
void fw_cal_read(fw_cal_t *cal, uint8_t page, uint32_t offset, uint8_t *dst, uint32_t length);
bool fw_cal_write_working(fw_cal_t *cal, uint32_t offset, const uint8_t *src, uint32_t length);
void fw_cal_reset_working(fw_cal_t *cal);
fw_rejection_t fw_cal_request_commit(fw_cal_t *cal);
void fw_cal_request_store(fw_cal_t *cal);
bool fw_cal_store_requested(fw_cal_t *cal);
bool fw_cal_take_store(fw_cal_t *cal, fw_params_t *out);
void fw_cal_store_done(fw_cal_t *cal);
void fw_cal_store_failed(fw_cal_t *cal, uint8_t store_state);
void fw_cal_status_image(fw_cal_t *cal, uint8_t *out);

uint32_t fw_crc32(const uint8_t *data, uint32_t length, uint32_t crc);
void fw_nvm_encode(uint8_t *out, const fw_params_t *values);
void fw_nvm_decode(fw_nvm_load_t *load, const uint8_t *data, uint32_t length);

bool fw_xcp_init(fw_xcp_t *x, fw_cal_t *cal, bool locked, uint32_t seed_state,
                 const volatile uint32_t *ticks);
uint8_t fw_xcp_handle(fw_xcp_t *x, const uint8_t *cto, uint8_t len, uint8_t *resp);
void fw_xcp_compute_key(const uint8_t *seed, uint8_t *key);
void fw_xcp_offer_daq(fw_xcp_t *x, bool on);
bool fw_xcp_daq_active(const fw_xcp_t *x, uint16_t event);
bool fw_xcp_daq_due(const fw_xcp_t *x, uint16_t event);
uint8_t fw_xcp_daq_event(fw_xcp_t *x, uint16_t event, const uint8_t *meas, uint16_t timestamp,
                         fw_daq_dto_t *out);
uint32_t fw_daq_pool_used(const fw_daq_t *d);
void fw_meas_sample(uint8_t *img, const fw_node_t *n);

uint8_t fw_crc8(uint16_t data_id, const uint8_t *data, uint8_t len);
void fw_e2e_rx_init(fw_e2e_rx_t *rx, uint16_t data_id, uint8_t length);
void fw_e2e_rx_lost(fw_e2e_rx_t *rx);
void fw_e2e_rx_begin(fw_e2e_rx_t *rx, bool new_period);
uint8_t fw_e2e_rx_frame(fw_e2e_rx_t *rx, const uint8_t *data, uint8_t len, uint8_t *voided);
void fw_e2e_rx_end(fw_e2e_rx_t *rx);

int fw_node_init(fw_node_t *n, const fw_can_driver_t *driver, fw_cal_t *calibration,
                 const fw_params_t *params);
void fw_node_reset(fw_node_t *n);
void fw_node_tick(fw_node_t *n);
void fw_node_tick_same_period(fw_node_t *n);
void fw_node_enable_timing(fw_node_t *n, bool trigger_frame);
void fw_node_note_timing(fw_node_t *n, int32_t period_err_us, int32_t reply_us);
void fw_node_note_overrun(fw_node_t *n);
void fw_node_apply_params(fw_node_t *n, const fw_params_t *params);

void fw_host_driver_init(fw_host_driver_t *d);
uint32_t fw_host_tick(fw_node_t *n, fw_host_driver_t *d, const uint8_t *rx, uint32_t rx_count,
                      bool new_period);
uint32_t fw_host_run(fw_node_t *n, fw_host_driver_t *d, uint8_t *rx, uint32_t rx_count,
                     uint32_t ticks);

int64_t fw_host_ssat(int64_t x, unsigned bits);
int64_t fw_host_div_round(int64_t a, int64_t b);
int64_t fw_host_rshift_round(int64_t x, unsigned n);

int32_t fw_cos2_q30(int64_t x_q16);
void fw_ilc58_init(fw_ilc58_t *s, const fw_params_t *p);
void fw_ilc58_reset(fw_ilc58_t *s);
void fw_ilc58_track(fw_ilc58_t *s, int32_t u_uv, int32_t e_prev_um);
int32_t fw_ilc58_step(fw_ilc58_t *s, int32_t e_um);
void fw_pid_init(fw_pid_t *s, const fw_params_t *p);
void fw_pid_reset(fw_pid_t *s);
void fw_pid_track(fw_pid_t *s, int32_t u_uv, int32_t e_prev_um);
int32_t fw_pid_step(fw_pid_t *s, int32_t e_um);
bool fw_learning_dc_ok(const fw_params_t *p);
void fw_lilc_setup(fw_lilc_t *s, const fw_params_t *p);
void fw_lilc_init(fw_lilc_t *s, const fw_params_t *p);
void fw_lilc_reset(fw_lilc_t *s);
void fw_lilc_track(fw_lilc_t *s, int32_t u_uv, int32_t e_prev_um);
void fw_lilc_note_missing(fw_lilc_t *s);
void fw_lilc_invalidate_trial(fw_lilc_t *s);
void fw_lilc_run_due_update(fw_lilc_t *s);
int32_t fw_lilc_step(fw_lilc_t *s, int32_t e_um, bool trial_start);
void fw_lilc_learn(fw_lilc_t *s);
void fw_it2_init(fw_it2_t *s, const fw_params_t *p);
void fw_it2_reset(fw_it2_t *s);
void fw_it2_track(fw_it2_t *s, int32_t u_uv, int32_t e_prev_um);
int32_t fw_it2_step(fw_it2_t *s, int32_t e_um);
void fw_tso_init(fw_tso_t *s, const fw_params_t *p);
void fw_tso_reset(fw_tso_t *s);
void fw_tso_track(fw_tso_t *s, int32_t u_uv, int32_t e_prev_um);
int32_t fw_tso_step(fw_tso_t *s, int32_t e_um);

/* the generated codec on raw values (tests hold it equal to firmware_model.codec) */
struct pneubench_plant_feedback_t {
    uint8_t crc; uint8_t alive_counter; uint8_t valve_timeout; uint8_t hard_stop_contact;
    uint8_t experiment_mismatch; uint32_t rod_position; uint16_t pressure_a; uint16_t pressure_b;
};
struct pneubench_valve_command_t {
    uint8_t crc; uint8_t alive_counter; uint8_t excitation_applied; int16_t valve_voltage;
};
struct pneubench_setpoint_t {
    uint8_t crc; uint8_t alive_counter; uint8_t enable; uint8_t trial_start;
    uint8_t controller_select; uint32_t position_setpoint;
};
struct pneubench_excitation_t { uint8_t crc; uint8_t alive_counter; int16_t excitation_voltage; };
struct pneubench_controller_status_t {
    uint8_t crc; uint8_t alive_counter; uint8_t node_state; uint8_t active_controller;
    uint8_t fault_flags; int16_t tracking_error; uint8_t rejected_frames; uint8_t timeout_count;
    uint8_t overrun_count;
};
struct pneubench_controller_timing_t {
    uint8_t crc; uint8_t alive_counter; uint8_t trigger; uint16_t period_error_p99;
    uint16_t period_error_max; uint16_t reply_latency_p99; uint8_t late_frames;
    uint8_t missing_frames;
};
int pneubench_plant_feedback_unpack(struct pneubench_plant_feedback_t *dst_p, const uint8_t *src_p,
                                    size_t size);
int pneubench_setpoint_unpack(struct pneubench_setpoint_t *dst_p, const uint8_t *src_p,
                              size_t size);
int pneubench_excitation_unpack(struct pneubench_excitation_t *dst_p, const uint8_t *src_p,
                                size_t size);
int pneubench_valve_command_pack(uint8_t *dst_p, const struct pneubench_valve_command_t *src_p,
                                 size_t size);
int pneubench_controller_status_pack(uint8_t *dst_p,
                                     const struct pneubench_controller_status_t *src_p,
                                     size_t size);
int pneubench_controller_timing_pack(uint8_t *dst_p,
                                     const struct pneubench_controller_timing_t *src_p,
                                     size_t size);
"""

SOURCE = """
#include "fw_e2e.h"
#include "fw_node.h"
#include "fw_nvm.h"
#include "fw_xcp.h"
#include "fw_meas.h"
#include "fw_host.h"
#include "pneubench.h"
"""


ROOT = Path(__file__).resolve().parent.parent


def _rel(path: Path) -> str:
    """A path relative to the project: setuptools refuses absolute ones (setup.py runs there)."""
    return path.relative_to(ROOT).as_posix()


ffibuilder = FFI()
ffibuilder.cdef(CDEF)
ffibuilder.set_source(
    firmware_c.EXTENSION,
    SOURCE,
    sources=[_rel(p) for p in firmware_c.FIRMWARE_SOURCES + firmware_c.HOST_SOURCES],
    include_dirs=[_rel(p) for p in firmware_c.INCLUDE_DIRS],
    extra_compile_args=["-std=c99", "-O2"],
)

if __name__ == "__main__":  # python firmware_c/build.py: the module in place, for development
    import os

    os.chdir(ROOT)
    built = Path(ffibuilder.compile(verbose=True))
    # under the name pip gives it (cffi builds for the stable ABI): a second name beside it
    # would shadow the next install's build (the interpreter's own suffix is looked up first)
    target = built.with_name("_fwc.abi3.so")
    os.replace(built, target)
    print(f"wrote {target}")
