//! `slcf export` and `slcf import`: float models to and from safetensors (PyTorch's tensor
//! format), the way weights trained in another framework come in and ours go out
//! (`crate::weights`, `docs/weights.md`).
use std::path::PathBuf;

use super::budget::ConfigName;
use crate::model_io::{LoadedModel, ModelIoError};
use crate::weights;

/// A tensor file format `slcf export` writes and `slcf import` reads.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// safetensors (`safetensors.torch.load_file` / `save_file` in PyTorch).
    Safetensors,
}

/// Arguments of `slcf export`.
#[derive(clap::Args, Debug)]
pub struct ExportArgs {
    /// Output format.
    #[arg(long, value_enum, default_value = "safetensors")]
    pub format: Format,
    /// A float (f32 or f16) `.slcf` model.
    pub model: PathBuf,
    /// The file to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// Arguments of `slcf import`.
#[derive(clap::Args, Debug)]
pub struct ImportArgs {
    /// Input format.
    #[arg(long, value_enum, default_value = "safetensors")]
    pub format: Format,
    /// The network the tensors are for (shapes are checked against it; the GDP constants and
    /// the initial-state variant come from the file's metadata when it has them).
    #[arg(long, value_enum)]
    pub config: ConfigName,
    /// The tensor file.
    pub input: PathBuf,
    /// The f32 `.slcf` model to write.
    #[arg(long)]
    pub out: PathBuf,
}

fn io(path: &std::path::Path) -> impl Fn(std::io::Error) -> ModelIoError + '_ {
    move |source| ModelIoError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes the model's tensors and configuration as safetensors.
pub fn export(a: ExportArgs) -> Result<(), Box<dyn std::error::Error>> {
    let Format::Safetensors = a.format;
    let loaded = LoadedModel::load(&a.model)?;
    let model = loaded.file();
    let st = weights::export(model).map_err(|e| format!("{}: {e}", a.model.display()))?;
    std::fs::write(&a.out, &st).map_err(io(&a.out))?;
    println!(
        "wrote {}: {} tensors, {} bytes ({:?} {})",
        a.out.display(),
        weights::float_tensors().count(),
        st.len(),
        model.precision(),
        weights::metadata(model.config())
            .get("config")
            .map_or("custom", String::as_str)
    );
    Ok(())
}

/// Reads a safetensors file, checks it against the configuration, writes an f32 `.slcf`.
pub fn import(a: ImportArgs) -> Result<(), Box<dyn std::error::Error>> {
    let Format::Safetensors = a.format;
    let raw = std::fs::read(&a.input).map_err(io(&a.input))?;
    let (base, name) = a.config.config();
    let model = weights::import(&raw, &base).map_err(|e| format!("{}: {e}", a.input.display()))?;
    std::fs::write(&a.out, &model).map_err(io(&a.out))?;
    println!(
        "wrote {}: {name} f32, {} bytes",
        a.out.display(),
        model.len()
    );
    Ok(())
}
