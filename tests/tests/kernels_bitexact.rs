//! The optimized int8 kernels equal the scalar reference bit for bit, through the public
//! `Kernels` interface: the kernels' conformance suite (`slcf_core::kernels::conformance`,
//! the one every backend runs, `docs/kernels.md`) with its full plan and every layer shape of
//! SLCF-S and SLCF-T, for every implementation this machine has (AVX2 and AVX-512 VNNI on
//! x86-64, and whatever `kernels::select()` returns).

use std::fmt;

use slcf_core::config::{SLCF_S, SLCF_T};
use slcf_core::kernels::conformance::{self, Bufs, Plan, Sink, RAW_BYTES};
use slcf_core::kernels::{self, Kernels};

/// Every implementation to check against the reference.
fn implementations() -> Vec<&'static dyn Kernels> {
    let mut v: Vec<&'static dyn Kernels> = vec![kernels::select()];
    #[cfg(target_arch = "x86_64")]
    {
        if let Some(k) = kernels::x86::avx2() {
            v.push(k);
        }
        if let Some(k) = kernels::x86::avx512_vnni() {
            v.push(k);
        }
    }
    v
}

/// The report lines of a run.
struct Lines(String);

impl Sink for Lines {
    fn line(&mut self, args: fmt::Arguments<'_>) {
        self.0.push_str(&args.to_string());
        self.0.push('\n');
    }
}

#[test]
fn every_implementation_conforms_at_random_and_layer_shapes() {
    let plan = Plan {
        seed: 0x5EED_0B17,
        gdp: 0,
        layers: &[SLCF_S, SLCF_T],
        ..Plan::FULL
    };
    let mut v: [Vec<u32>; 8] = RAW_BYTES.map(|n| vec![0u32; n / 4]);
    for k in implementations() {
        let [x, x2, want, got, w, words, ha, hb] = v
            .each_mut()
            .map(|b| bytemuck::cast_slice_mut(b.as_mut_slice()));
        let mut b = Bufs::new((x, x2, want, got, w, words, ha, hb)).expect("sized, aligned");
        let mut lines = Lines(String::new());
        let s = conformance::run(k, &mut b, &plan, &mut lines);
        s.report(k.name(), &mut lines);
        eprint!("{}", lines.0);
        assert!(s.passed(), "{}:\n{}", k.name(), lines.0);
        assert_eq!(s.ran().count(), 19, "{}", lines.0);
    }
}
