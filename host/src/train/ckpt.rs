//! Checkpoints (`out/ckpt/`: model, optimizer state, `state.json`) and the run log
//! (`out/log.jsonl`).

use std::io::Write;
use std::path::Path;

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::store::ModuleRecord;
use serde::{Deserialize, Serialize};
use slcf_core::config::Config;

use super::error::TrainError;
use super::net::SlcfNet;
use super::validate::ValRecord;

#[derive(Clone, Debug, Serialize, Deserialize)]
pub(crate) struct CkptState {
    pub(crate) step: u64,
    pub(crate) seed: u64,
    pub(crate) config: Config,
    pub(crate) class_weight: Vec<f32>,
    pub(crate) losses: Vec<(u64, f64)>,
    pub(crate) val: Vec<ValRecord>,
    /// Offset applied to `cls.b[0]` by the calibration (None when not run).
    #[serde(default)]
    pub(crate) step_calibrated: Option<f32>,
}

pub(crate) fn write_log(path: &Path, v: &serde_json::Value) -> Result<(), TrainError> {
    let io = |source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(io)?;
    writeln!(f, "{v}").map_err(io)
}

pub(crate) fn save_ckpt(
    dir: &Path,
    net: &SlcfNet,
    optim: &ModuleOptimizer,
    st: &CkptState,
) -> Result<(), TrainError> {
    let bad = |why: String| TrainError::Checkpoint {
        path: dir.to_path_buf(),
        why,
    };
    let tmp = dir.with_extension("tmp");
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(|source| TrainError::Io {
        path: tmp.clone(),
        source,
    })?;
    net.clone()
        .save_file(tmp.join("model.bpk"))
        .map_err(|e| bad(e.to_string()))?;
    optim
        .save(tmp.join("optim.bpk"))
        .map_err(|e| bad(e.to_string()))?;
    let js = serde_json::to_vec_pretty(st).map_err(|e| bad(e.to_string()))?;
    std::fs::write(tmp.join("state.json"), js).map_err(|source| TrainError::Io {
        path: tmp.join("state.json"),
        source,
    })?;
    let _ = std::fs::remove_dir_all(dir);
    std::fs::rename(&tmp, dir).map_err(|source| TrainError::Io {
        path: dir.to_path_buf(),
        source,
    })
}

pub(crate) fn load_ckpt(
    dir: &Path,
    net: SlcfNet,
    optim: ModuleOptimizer,
) -> Result<(SlcfNet, ModuleOptimizer, CkptState), TrainError> {
    let bad = |why: String| TrainError::Checkpoint {
        path: dir.to_path_buf(),
        why,
    };
    let js = std::fs::read(dir.join("state.json")).map_err(|source| TrainError::Io {
        path: dir.join("state.json"),
        source,
    })?;
    let st: CkptState = serde_json::from_slice(&js).map_err(|e| bad(e.to_string()))?;
    let rec = ModuleRecord::load(dir.join("model.bpk")).map_err(|e| bad(e.to_string()))?;
    let net = net.try_load_record(rec).map_err(|e| bad(e.to_string()))?;
    let optim = optim
        .load(dir.join("optim.bpk"))
        .map_err(|e| bad(e.to_string()))?;
    Ok((net, optim, st))
}
