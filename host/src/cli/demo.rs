//! `slcf demo`: the whole chain (quantize if needed, eval in all precisions, pictures) on the
//! real excerpt shipped in `data/demo/`.
use std::path::PathBuf;

use super::eval::{print_outcome, progress_bar};
use crate::demo::{make_excerpt, run_demo, shipped_path, DemoOptions, DEMO_DATA, DEMO_SEQ};

/// Arguments of `slcf demo` (all optional).
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The f32 model (default: the shipped models/slcf-s.f32.slcf).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The int8 model (default: models/slcf-s.int8.slcf if present, else quantize on the excerpt).
    #[arg(long)]
    pub int8: Option<PathBuf>,
    /// The dataset root of the excerpt (default: the shipped data/demo).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Output folder.
    #[arg(long, default_value = crate::demo::DEMO_OUT)]
    pub out: PathBuf,
    /// Leave out the float reference column (burn's forward pass; on when built with `train`).
    #[arg(long)]
    pub no_reference: bool,
    /// Maintainers: rebuild the excerpt from this kitti-mini root into --data (default data/demo)
    /// instead of running the demo.
    #[arg(long, value_name = "KITTI_ROOT")]
    pub make_excerpt: Option<PathBuf>,
    /// With --make-excerpt: how many frames (from 000000) to ship.
    #[arg(long, default_value_t = 3)]
    pub excerpt_frames: u32,
}

/// Runs `slcf demo`.
pub fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    if let Some(src) = &a.make_excerpt {
        let dst = a.data.clone().unwrap_or_else(|| PathBuf::from(DEMO_DATA));
        let frames: Vec<u32> = (0..a.excerpt_frames).collect();
        let st = make_excerpt(src, DEMO_SEQ, &frames, &dst)?;
        for (f, (i, k)) in st
            .frames
            .iter()
            .zip(st.points_in.iter().zip(&st.points_kept))
        {
            println!("frame {f:06}: kept {k} of {i} points");
        }
        println!(
            "wrote {} files, {} bytes, under {}",
            st.files.len(),
            st.bytes,
            dst.display()
        );
        return Ok(());
    }
    let mut opts = DemoOptions::shipped();
    if let Some(m) = a.model {
        opts.model = m;
    }
    if let Some(m) = a.int8 {
        opts.int8 = Some(m);
    }
    if let Some(d) = a.data {
        opts.data = d;
    } else {
        opts.data = shipped_path(DEMO_DATA);
    }
    opts.out = a.out;
    if a.no_reference {
        opts.reference = false;
    }
    println!(
        "slcf demo: sequence {DEMO_SEQ} of {} with {}",
        opts.data.display(),
        opts.model.display()
    );
    let (bar, mut handler) = progress_bar();
    let r = run_demo(&opts, &mut handler);
    bar.finish_and_clear();
    let o = r?;
    println!("{}", o.int8_note);
    print_outcome(&o.eval, &opts.out);
    println!(
        "demo finished in {:.1} s; open {}",
        o.seconds,
        o.eval.markdown.display()
    );
    Ok(())
}
