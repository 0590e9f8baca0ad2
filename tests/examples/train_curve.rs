//! Redraws a training run's curve from its `log.jsonl` (every step's loss and every validation
//! record the run directory has logged, across resumed and continued runs), with the trainer's
//! chart code.
//!
//! ```sh
//! cargo run --release -p slcf-tests --features train --example train_curve -- \
//!     target/slcf-train-s/log.jsonl models/slcf-s.curve.png
//! ```

use std::collections::BTreeMap;
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1).map(PathBuf::from);
    let (log, out) = match (args.next(), args.next()) {
        (Some(l), Some(o)) => (l, o),
        _ => return Err("usage: train_curve LOG.jsonl OUT.png".into()),
    };
    let text = std::fs::read_to_string(&log).map_err(|e| format!("{}: {e}", log.display()))?;
    // Later records of a step win (a resumed run may repeat steps after its last checkpoint).
    let mut loss = BTreeMap::new();
    let mut val = BTreeMap::new();
    for (n, line) in text.lines().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line)
            .map_err(|e| format!("{} line {}: {e}", log.display(), n + 1))?;
        let Some(step) = v.get("step").and_then(|s| s.as_u64()) else {
            continue;
        };
        if let Some(l) = v.get("loss").and_then(|l| l.as_f64()) {
            loss.insert(step, l);
        }
        if let Some(f) = v.get("val_fov") {
            let g = |k: &str| f.get(k).and_then(|x| x.as_f64()).unwrap_or(f64::NAN);
            val.insert(step, (g("iou"), g("miou")));
        }
    }
    let loss: Vec<(u64, f64)> = loss.into_iter().collect();
    let val: Vec<(u64, f64, f64)> = val.into_iter().map(|(s, (i, m))| (s, i, m)).collect();
    slcf_host::train::plot::draw(&out, &loss, &val)?;
    println!(
        "{}: {} loss points (steps {}..={}), {} validation points",
        out.display(),
        loss.len(),
        loss.first().map_or(0, |p| p.0),
        loss.last().map_or(0, |p| p.0),
        val.len()
    );
    Ok(())
}
