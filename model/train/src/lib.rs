//! `corridor_vla._corridor`: the corridor core (crate `corridor`) on numpy batches.
//!
//! The training loss must be the exact code the executor runs (docs/method.md), so this module
//! only marshals: it validates shapes, dtypes and parameters with errors that name the Python
//! argument, borrows C-contiguous arrays without copying, releases the GIL and splits the batch
//! into contiguous sub-batches, claimed by the calling thread and by helper threads kept between
//! calls (`pool`), each calling the `corridor::batch` entry points.
//! Samples are independent, so the result does not depend on the thread count.
//!
//! Conventions are the core's: 0-based anchor step indices, PyTorch's SmoothL1 Huber (`beta`),
//! `L_buf` without the paper's constant 1/K Σ_k, `w_τ = 2τ/(T(T+1))` with τ = index + 1.
//!
//! It also exports the wire contract of `corridor::msg` (capacities, action columns, message
//! layout tables, executor states, fault classes, task ids, state fields) and the bundle's
//! `[corridor]` section, so the Python side never keeps copies of them (`corridor_vla.wire`).
//!
//! Modules: `args` (argument checks and conversions), `errors` (the Python exceptions), `pool`
//! (threads), `kernels` (the batch functions), `contract` (the exports). A new Python function
//! is registered in `_corridor` below, one line each.

mod args;
mod contract;
mod errors;
mod kernels;
mod pool;

use corridor::{K_MAX, T_MAX};
use pyo3::prelude::*;

/// The extension module `corridor_vla._corridor`.
#[pymodule]
fn _corridor(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(kernels::select_anchors, m)?)?;
    m.add_function(wrap_pyfunction!(kernels::corridor_width, m)?)?;
    m.add_function(wrap_pyfunction!(kernels::corridor_loss, m)?)?;
    m.add_function(wrap_pyfunction!(kernels::corridor_loss_sum_into, m)?)?;
    m.add_function(wrap_pyfunction!(kernels::anchor_loss, m)?)?;
    m.add_function(wrap_pyfunction!(contract::example_bytes, m)?)?;
    m.add_function(wrap_pyfunction!(contract::state_field_widths, m)?)?;
    m.add_function(wrap_pyfunction!(contract::corridor_section, m)?)?;
    m.add_function(wrap_pyfunction!(contract::cameras_hash, m)?)?;
    m.add_function(wrap_pyfunction!(contract::frame_check, m)?)?;
    m.add_function(wrap_pyfunction!(contract::observation_digest, m)?)?;
    m.add_function(wrap_pyfunction!(contract::rtc_mask, m)?)?;
    m.add_function(wrap_pyfunction!(contract::rtc_guidance_weight, m)?)?;
    m.add_function(wrap_pyfunction!(contract::rtc_catch_up_weights, m)?)?;
    m.add("T_MAX", T_MAX)?;
    m.add("K_MAX", K_MAX)?;
    contract::add_constants(m)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
