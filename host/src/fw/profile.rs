//! The per-stage profile of a firmware run: the engine logs `stage NAME: N ticks` for every
//! stage of every frame (`slcf_firmware::infer::EngineInference::with_stage_clock`); this
//! collects those lines from the decoded defmt log into a table.

use slcf_core::config::{Config, LAYERS};

/// Ticks of one stage over the frames of a run, in log order.
#[derive(Clone, Debug, PartialEq)]
pub struct StageTicks {
    /// The stage's name ("e1", "gdp", "warp map L1").
    pub name: String,
    /// Ticks of the stage in each frame it ran.
    pub ticks: Vec<u64>,
}

impl StageTicks {
    /// The median over frames (the upper one of an even count); 0 when empty.
    pub fn median(&self) -> u64 {
        let mut t = self.ticks.clone();
        t.sort_unstable();
        t.get(t.len() / 2).copied().unwrap_or(0)
    }

    /// The multiply-accumulates of the stage under `cfg` (0 unless it is a conv layer).
    pub fn macs(&self, cfg: &Config) -> u64 {
        LAYERS
            .iter()
            .find(|l| l.name() == self.name)
            .map_or(0, |&l| cfg.layer_macs(l))
    }
}

/// The stages found in `log`, in the order they first appear; lines that are not stage
/// records are ignored (the log also holds frame and session lines).
pub fn parse(log: &str) -> Vec<StageTicks> {
    let mut out: Vec<StageTicks> = Vec::new();
    for line in log.lines() {
        let Some(rest) = line.find("stage ").map(|i| &line[i + "stage ".len()..]) else {
            continue;
        };
        let Some((name, tail)) = rest.rsplit_once(": ") else {
            continue;
        };
        let Some(n) = tail
            .trim()
            .strip_suffix("ticks")
            .and_then(|t| t.trim().parse::<u64>().ok())
        else {
            continue;
        };
        match out.iter_mut().find(|s| s.name == name) {
            Some(s) => s.ticks.push(n),
            None => out.push(StageTicks {
                name: name.to_string(),
                ticks: vec![n],
            }),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use slcf_core::config::SLCF_S;

    #[test]
    fn stage_lines_are_collected_per_stage() {
        let log = "ready: image 1220x370\n\
                   stage prep: 100 ticks\n\
                   stage e1: 3000 ticks\n\
                   stage warp map L1: 70 ticks\n\
                   frame 0: 5383998679 instructions\n\
                   stage prep: 90 ticks\n\
                   stage e1: 3100 ticks\n\
                   stage e1: garbage ticks\n";
        let p = parse(log);
        assert_eq!(p.len(), 3);
        assert_eq!(p[0].ticks, vec![100, 90]);
        assert_eq!(p[1].name, "e1");
        assert_eq!(p[1].median(), 3100);
        assert_eq!(p[2].name, "warp map L1");
        assert_eq!(
            p[1].macs(&SLCF_S),
            SLCF_S.layer_macs(slcf_core::config::LayerId::E1)
        );
        assert_eq!(p[2].macs(&SLCF_S), 0);
        assert!(parse("no stages here").is_empty());
    }
}
