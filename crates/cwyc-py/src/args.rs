//! Strict conversion of Python arguments, and the bounds of every size and count the wheel
//! accepts.
//!
//! pyo3's own conversions let `True` pass as `1`, raise `OverflowError` for `-1` and
//! `TypeError` for `1.5`; here a bool is not an integer, a float is not an integer, a string
//! is not a number, and every rejection is a `cwyc` exception whose message names the
//! argument (and, for a value out of range, the allowed range).

use numpy::{PyArrayDescrMethods, PyReadonlyArrayDyn, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyString};

use crate::{ActionError, ConfigError};

/// An inclusive range `(lo, hi)` of an integer argument.
pub(crate) type Bounds = (u64, u64);

/// `Arena.render(size)` and `ToolUseEnv(render_size=…)`, pixels per side.
pub(crate) const RENDER_SIZE: Bounds = (16, 4096);
/// Arenas of a `VecArena` / `ToolUseVectorEnv` (about 23 kB each).
pub(crate) const NUM_ENVS: Bounds = (1, 4096);
/// Worker threads of training and the analyses (`reachability` keeps 8 arenas per thread).
pub(crate) const THREADS: Bounds = (1, 256);
/// Episodes per task of `evaluate` (one arena each).
pub(crate) const EPISODES: Bounds = (1, 10_000);
/// Points per side of `reachability`'s grid (each tried from `starts` start states).
pub(crate) const REACH_GRID: Bounds = (1, 100);
/// Start states per grid point of `reachability`.
pub(crate) const STARTS: Bounds = (1, 1000);
/// Points per side of `goal_value_map`'s grid.
pub(crate) const VALUE_GRID: Bounds = (1, 1000);
/// Seeds (of the arena's episodes and of runs): any unsigned 64-bit integer.
pub(crate) const SEED: Bounds = (0, u64::MAX);
/// The config's own bounds (`cwyc_core::experiment::settings::limits`, the one place they
/// are defined and checked, by the config's validation), as `cwyc.LIMITS` shows them.
mod config_limits {
    use super::Bounds;
    use cwyc_core::experiment::settings::limits;

    pub(crate) const ROLLOUTS: Bounds = (1, limits::ROLLOUTS as u64);
    pub(crate) const EPISODE_LEN: Bounds = (1, limits::EPISODE_LEN as u64);
    pub(crate) const HIDDEN_WIDTH: Bounds = (1, limits::HIDDEN_WIDTH as u64);
    pub(crate) const HIDDEN_LAYERS: Bounds = (0, limits::HIDDEN_LAYERS as u64);
    pub(crate) const BATCH_SIZE: Bounds = (1, limits::BATCH_SIZE as u64);
}
pub(crate) use config_limits::{BATCH_SIZE, EPISODE_LEN, HIDDEN_LAYERS, HIDDEN_WIDTH, ROLLOUTS};

/// Every bound by name, as the module attribute `cwyc._cwyc.LIMITS` (the Python side checks
/// its own arguments against the same numbers).
pub(crate) fn limits<'py>(py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (name, (lo, hi)) in [
        ("render_size", RENDER_SIZE),
        ("num_envs", NUM_ENVS),
        ("threads", THREADS),
        ("episodes", EPISODES),
        ("reachability_grid", REACH_GRID),
        ("starts", STARTS),
        ("value_grid", VALUE_GRID),
        ("seed", SEED),
        ("rollouts", ROLLOUTS),
        ("episode_len", EPISODE_LEN),
        ("hidden_width", HIDDEN_WIDTH),
        ("hidden_layers", HIDDEN_LAYERS),
        ("batch_size", BATCH_SIZE),
    ] {
        d.set_item(name, (lo, hi))?;
    }
    Ok(d)
}

/// `type value` for a message, the repr cut to a readable length.
pub(crate) fn describe(obj: &Bound<'_, PyAny>) -> String {
    let ty = obj
        .get_type()
        .name()
        .map_or_else(|_| "object".to_string(), |n| n.to_string());
    let repr = obj
        .repr()
        .map_or_else(|_| "?".to_string(), |r| r.to_string());
    let repr = if repr.chars().count() > 60 {
        format!("{}…", repr.chars().take(60).collect::<String>())
    } else {
        repr
    };
    format!("{ty} {repr}")
}

/// Whether `obj` is a Python or NumPy bool.
fn is_bool(obj: &Bound<'_, PyAny>) -> bool {
    obj.is_instance_of::<PyBool>()
        || obj
            .get_type()
            .name()
            .is_ok_and(|n| n.to_cow().is_ok_and(|n| n == "bool" || n == "bool_"))
}

/// An integer argument within `bounds` (a Python `int` or an object with `__index__`, such as
/// a NumPy integer; not a bool, a float or a string). Errors are `ConfigError`s naming `name`.
pub(crate) fn int_in(obj: &Bound<'_, PyAny>, name: &str, bounds: Bounds) -> PyResult<u64> {
    let (lo, hi) = bounds;
    let range = || format!("{name} must be an integer in [{lo}, {hi}]");
    if is_bool(obj) {
        return Err(ConfigError::new_err(format!(
            "{}, got {}",
            range(),
            describe(obj)
        )));
    }
    // Not an integer (a float, a string) or beyond 128 bits: both out of the range.
    let value: i128 = obj
        .extract::<i128>()
        .map_err(|_| ConfigError::new_err(format!("{}, got {}", range(), describe(obj))))?;
    if value < i128::from(lo) || value > i128::from(hi) {
        return Err(ConfigError::new_err(format!("{}, got {value}", range())));
    }
    Ok(u64::try_from(value).expect("invariant: within u64 bounds"))
}

/// [`int_in`] as a `usize`.
pub(crate) fn usize_in(obj: &Bound<'_, PyAny>, name: &str, bounds: Bounds) -> PyResult<usize> {
    let v = int_in(obj, name, bounds)?;
    usize::try_from(v).map_err(|_| ConfigError::new_err(format!("{name}: {v} is too large")))
}

/// `None` or [`usize_in`].
pub(crate) fn opt_usize_in(
    obj: Option<&Bound<'_, PyAny>>,
    name: &str,
    bounds: Bounds,
) -> PyResult<Option<usize>> {
    match obj {
        None => Ok(None),
        Some(o) if o.is_none() => Ok(None),
        Some(o) => usize_in(o, name, bounds).map(Some),
    }
}

/// A `str` argument.
pub(crate) fn string(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<String> {
    obj.cast::<PyString>()
        .map_err(|_| ConfigError::new_err(format!("{name} must be a str, got {}", describe(obj))))?
        .to_cow()
        .map(|s| s.into_owned())
        .map_err(|e| ConfigError::new_err(format!("{name}: {e}")))
}

/// `None` or a `str`.
pub(crate) fn opt_string(obj: Option<&Bound<'_, PyAny>>, name: &str) -> PyResult<Option<String>> {
    match obj {
        None => Ok(None),
        Some(o) if o.is_none() => Ok(None),
        Some(o) => string(o, name).map(Some),
    }
}

/// A `bool` argument (Python or NumPy bool; not an integer).
pub(crate) fn boolean(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<bool> {
    if !is_bool(obj) {
        return Err(ConfigError::new_err(format!(
            "{name} must be a bool, got {}",
            describe(obj)
        )));
    }
    obj.is_truthy()
}

/// The values of a real-valued array argument (`name`: `action`, `actions`) and its shape,
/// as `f32`. Any array-like of integers or floats is accepted; bools, complex numbers,
/// strings and objects are not. Finite values beyond `f32`'s range saturate at its largest
/// finite value (the arena clips forces to [-1, 1]); NaN and infinities stay so the arena
/// rejects them naming the component.
pub(crate) fn real_array(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<(Vec<usize>, Vec<f32>)> {
    refuse_masked(obj, name)?;
    if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'_, f32>>() {
        return Ok((a.shape().to_vec(), a.as_array().iter().copied().collect()));
    }
    let py = obj.py();
    let as_action_err = |e: PyErr| {
        if e.is_instance_of::<PyException>(py) {
            ActionError::new_err(format!("{name} must be an array of real numbers: {e}"))
        } else {
            e // KeyboardInterrupt, SystemExit: not ours to rename
        }
    };
    let arr = py
        .import("numpy")?
        .call_method1("asarray", (obj,))
        .map_err(as_action_err)?;
    let untyped = arr
        .cast::<PyUntypedArray>()
        .map_err(|_| ActionError::new_err(format!("{name} must be an array of real numbers")))?;
    let dtype = untyped.dtype();
    if !matches!(dtype.kind(), b'i' | b'u' | b'f') {
        return Err(ActionError::new_err(format!(
            "{name} must be real numbers, got dtype {}",
            dtype
                .str()
                .map_or_else(|_| "?".to_string(), |s| s.to_string())
        )));
    }
    let shape = untyped.shape().to_vec();
    let wide = arr
        .call_method1("astype", ("float64",))
        .map_err(as_action_err)?;
    let values: PyReadonlyArrayDyn<'_, f64> = wide.extract().map_err(|e: PyErr| {
        ActionError::new_err(format!("{name} must be an array of real numbers: {e}"))
    })?;
    let max = f64::from(f32::MAX);
    let out = values
        .as_array()
        .iter()
        .map(|&v| {
            if v.is_finite() {
                v.clamp(-max, max) as f32
            } else {
                v as f32
            }
        })
        .collect();
    Ok((shape, out))
}

/// A NumPy masked array is refused: its mask would be ignored (its data, masked entries
/// included, would be used), so an `ActionError` says so instead.
pub(crate) fn refuse_masked(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<()> {
    // Only an ndarray subclass can be one (a plain list or array is not: no import then).
    if obj
        .get_type()
        .name()
        .is_ok_and(|n| n.to_cow().is_ok_and(|n| n == "ndarray"))
    {
        return Ok(());
    }
    let masked = obj
        .py()
        .import("numpy.ma")
        .and_then(|ma| ma.call_method1("isMaskedArray", (obj,)))
        .and_then(|r| r.is_truthy())
        .unwrap_or(false);
    if masked {
        return Err(ActionError::new_err(format!(
            "{name} is a masked array: its mask would be ignored; give the values to use \
             (e.g. {name}.filled(0))"
        )));
    }
    Ok(())
}

/// A shape as Python writes it: `(2,)`, `(4, 2)`.
pub(crate) fn shape_str(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}
