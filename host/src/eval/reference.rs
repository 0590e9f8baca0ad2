//! The float reference as an extra column (`train` feature): the training framework's (burn)
//! forward pass of the f32 model, stepped frame by frame with its own recurrent state, on
//! exactly the inputs the core engines see (the same image crop, sparse depth, depth prior,
//! L1 voxel-pixel and voxel-depth tables from the same camera, the same LiDAR poses).
//!
//! Its labels are scored like a precision ("reference") and compared with the core f32 engine's
//! (label agreement): core-f32 matching the framework is what proves the core's graph.

use std::path::Path;

use burn::tensor::{Device, Tensor};
use slcf_core::camera::Camera;
use slcf_core::config::Config;
use slcf_core::depth_prior;
use slcf_core::fov::{self, NO_PIXEL};
use slcf_core::grid::Grid;

use super::{models::config_differences, EvalError};
use crate::frames::FrameData;
use crate::train::export::load_slcf;
use crate::train::frame::{frame_tensors, Augment, PreparedFrame};
use crate::train::net::SlcfNet;
use crate::train::prepare::warp_maps;
use crate::train::validate::argmax_labels;

/// The burn network of a float model, its L1 tables and its recurrent state.
pub struct Reference {
    net: SlcfNet,
    cfg: Config,
    device: Device,
    vox_pix: Vec<u32>,
    vox_depth: Vec<u16>,
    prev: Option<(PreparedFrame, Tensor<5>, Tensor<5>)>,
}

fn err(what: &str, why: impl std::fmt::Display) -> EvalError {
    EvalError::Reference(format!("{what}: {why}"))
}

impl Reference {
    /// Loads `model` (f32, configuration `cfg`) into burn's CPU backend and builds the L1 tables
    /// of `camera`.
    pub fn new(model: &Path, cfg: &Config, camera: &Camera) -> Result<Reference, EvalError> {
        let device = crate::train::device(false).map_err(|e| err("device", e))?;
        let (net, ncfg) =
            load_slcf(model, &device).map_err(|e| err("loading the model into burn", e))?;
        // The float reference is burn's own forward, independent of the fast training ops.
        let net = net.with_ops(crate::train::fast::OpSet::Burn);
        let diff = config_differences(cfg, &ncfg);
        if !diff.is_empty() {
            return Err(err(
                "configuration read back by burn differs",
                diff.join("; "),
            ));
        }
        let grid = Grid::new(cfg.grid_scale(0)).map_err(|e| err("grid", format!("{e:?}")))?;
        let mut vox_pix = vec![NO_PIXEL; grid.len()];
        let mut vox_depth = vec![0u16; grid.len()];
        fov::voxel_pixel_table(
            camera,
            &grid,
            cfg.img_div as usize,
            &mut vox_pix,
            &mut vox_depth,
        )
        .map_err(|e| err("L1 tables", format!("{e:?}")))?;
        Ok(Reference {
            net,
            cfg: *cfg,
            device,
            vox_pix,
            vox_depth,
            prev: None,
        })
    }

    /// Runs one frame and returns its labels at L1 (flat order). `seq_start` starts from the
    /// learned initial state.
    pub fn step(&mut self, fd: &FrameData, seq_start: bool) -> Result<Vec<u8>, EvalError> {
        self.step_logits(fd, seq_start).map(|(labels, _)| labels)
    }

    /// [`Reference::step`] that also returns the class logits at L1 (`[classes][L1]`, the
    /// layout of `Engine::logits_f32`), for comparing the core f32 engine with burn.
    pub fn step_logits(
        &mut self,
        fd: &FrameData,
        seq_start: bool,
    ) -> Result<(Vec<u8>, Vec<f32>), EvalError> {
        let img = self.cfg.image();
        let mut prior = vec![0u16; img.len()];
        let mut scratch = vec![0u16; img.len()];
        depth_prior::complete(&fd.sparse_depth, img.w, img.h, &mut prior, &mut scratch)
            .map_err(|e| err("depth prior", format!("{e:?}")))?;
        let vox_prior = self
            .vox_pix
            .iter()
            .map(|&p| {
                if p == NO_PIXEL {
                    0
                } else {
                    prior.get(p as usize).copied().unwrap_or(0)
                }
            })
            .collect();
        let m = fd.pose.matrix();
        let mut t_velo = [0.0; 16];
        for (r, row) in m.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                if let Some(t) = t_velo.get_mut(r * 4 + c) {
                    *t = *v;
                }
            }
        }
        let pf = PreparedFrame {
            seq: String::new(),
            frame: fd.frame,
            image: fd.image.clone(),
            img_w: img.w as u32,
            img_h: img.h as u32,
            vox_pix: self.vox_pix.clone(),
            vox_depth: self.vox_depth.clone(),
            vox_prior,
            labels_l1: Vec::new(),
            labels_full: Vec::new(),
            scan_occ: Vec::new(),
            fov_full: Vec::new(),
            t_velo,
            pix_labels: Vec::new(),
        };
        let prev = if seq_start { None } else { self.prev.take() };
        let (maps, state) = match prev {
            Some((pp, h1, h2)) => (Some(warp_maps(&self.cfg, &pp, &pf)), Some((h1, h2))),
            None => (None, None),
        };
        let ft = frame_tensors(
            &self.cfg,
            &pf,
            &Augment::NONE,
            maps.as_ref().map(|(a, b)| (a.as_slice(), b.as_slice())),
            &self.device,
        );
        let o = self.net.forward(&self.cfg, &ft, state);
        let labels = argmax_labels(&o.logits);
        let logits = crate::train::net::tensor_vec(o.logits.clone().to_data());
        self.prev = Some((pf, o.h1, o.h2));
        Ok((labels, logits))
    }
}
