//! Locating and loading the ONNX Runtime shared library (once per process).

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use ort::environment::Environment;

use crate::DetectError;

/// The environment is process-global in ONNX Runtime; keep the one we made.
static ENVIRONMENT: Mutex<Option<Environment>> = Mutex::new(None);

fn lib_file_name() -> String {
    format!(
        "{}onnxruntime{}",
        std::env::consts::DLL_PREFIX,
        std::env::consts::DLL_SUFFIX
    )
}

/// Files named like the ONNX Runtime library in `dir` (`libonnxruntime.so`, `libonnxruntime.so.1.31.1`),
/// the versioned ones first, highest version first.
fn libraries_in(dir: &Path) -> Vec<PathBuf> {
    let base = lib_file_name();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut found: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n == base || n.starts_with(&format!("{base}.")))
        })
        .collect();
    found.sort();
    found.reverse();
    found
}

/// `onnxruntime/capi` folders of pip installs: the active virtual environment or conda prefix,
/// the user's `~/.local`, and the system prefixes.
fn pip_capi_dirs() -> Vec<PathBuf> {
    let mut prefixes: Vec<PathBuf> = Vec::new();
    for var in ["VIRTUAL_ENV", "CONDA_PREFIX"] {
        if let Some(v) = std::env::var_os(var) {
            prefixes.push(PathBuf::from(v));
        }
    }
    if let Some(home) = std::env::var_os("HOME") {
        prefixes.push(PathBuf::from(home).join(".local"));
    }
    prefixes.push("/usr/local".into());
    prefixes.push("/usr".into());
    let mut dirs = Vec::new();
    for prefix in prefixes {
        let lib = prefix.join("lib");
        let Ok(entries) = std::fs::read_dir(&lib) else {
            continue;
        };
        let mut pythons: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("python3"))
            })
            .collect();
        pythons.sort();
        for py in pythons {
            for site in ["site-packages", "dist-packages"] {
                let capi = py.join(site).join("onnxruntime").join("capi");
                if capi.is_dir() {
                    dirs.push(capi);
                }
            }
        }
    }
    dirs
}

/// Where the library is looked for, in order, each with a description for error messages.
///
/// 1. the path given to the builder (`runtime_library`);
/// 2. `ORT_DYLIB_PATH`;
/// 3. `libonnxruntime.so*` next to the executable (and in its parent folder, for `cargo test`'s `deps/`);
/// 4. `.cache/ort/` under the current folder (where `.ci/install` puts it);
/// 5. a pip-installed `onnxruntime` package's `capi/` folder (virtualenv, conda, `~/.local`, system);
/// 6. the system loader's search path (`LD_LIBRARY_PATH`, `ldconfig`).
///
/// An explicit path (1 or 2) that fails to load is an error at once, so a wrong setting is not
/// silently replaced by another library.
pub(crate) fn candidates(explicit: Option<&Path>) -> (Vec<(PathBuf, String)>, bool) {
    if let Some(p) = explicit {
        return (
            vec![(p.to_path_buf(), "the configured runtime library".into())],
            true,
        );
    }
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        return (vec![(PathBuf::from(p), "ORT_DYLIB_PATH".into())], true);
    }
    let mut out: Vec<(PathBuf, String)> = Vec::new();
    if let Some(exe_dir) = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_path_buf))
    {
        for dir in [
            Some(exe_dir.clone()),
            exe_dir.parent().map(Path::to_path_buf),
        ]
        .into_iter()
        .flatten()
        {
            for p in libraries_in(&dir) {
                out.push((p, "next to the executable".into()));
            }
        }
    }
    for p in libraries_in(Path::new(".cache/ort")) {
        out.push((p, ".cache/ort (from .ci/install)".into()));
    }
    for dir in pip_capi_dirs() {
        for p in libraries_in(&dir) {
            out.push((p, "pip-installed onnxruntime".into()));
        }
    }
    out.push((
        PathBuf::from(lib_file_name()),
        "the system library path".into(),
    ));
    (out, false)
}

/// The process's ONNX Runtime environment, loading the library on first use.
///
/// Other ONNX models of the workspace (the learned features of `traffic-calib`) share it: ONNX
/// Runtime has one environment per process. `explicit` is a library path to use instead of the
/// search (`ORT_DYLIB_PATH`, next to the executable, `.cache/ort/`, a pip install, the system
/// path); a library that is found nowhere or fails to load is an error, not a panic.
pub fn onnx_environment(explicit: Option<&Path>) -> Result<Environment, DetectError> {
    environment(explicit)
}

pub(crate) fn environment(explicit: Option<&Path>) -> Result<Environment, DetectError> {
    let mut guard = ENVIRONMENT
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some(env) = guard.as_ref() {
        return Ok(env.clone());
    }
    let (candidates, explicit) = candidates(explicit);
    let mut failures = Vec::new();
    for (path, source) in &candidates {
        match ort::init_from(path) {
            Ok(builder) => {
                let env =
                    builder
                        .with_name("traffic-net")
                        .build()
                        .map_err(|e| DetectError::Runtime {
                            reason: format!(
                                "{} loaded but creating the environment failed: {e}",
                                path.display()
                            ),
                        })?;
                log::info!("ONNX Runtime loaded from {} ({source})", path.display());
                *guard = Some(env.clone());
                return Ok(env);
            }
            Err(e) => {
                failures.push(format!("{source} {}: {e}", path.display()));
                if explicit {
                    break;
                }
            }
        }
    }
    Err(DetectError::Runtime {
        reason: format!("tried {}", failures.join("; ")),
    })
}
