//! `ModelFile::parse` on arbitrary bytes, twice: as given (magic, version, lengths, CRC all
//! fuzzed), and with the prelude and CRC repaired so that most executions reach the header
//! decoding and the tensor-table checks behind the CRC. On `Ok`, every accessor a consumer uses
//! is called and its length checked against the configuration.
#![no_main]

use libfuzzer_sys::fuzz_target;
use slcf_core::config::{Precision, LAYERS};
use slcf_core::model::{
    AlignedBytes, ModelFile, TensorId, CRC, CRC_LEN, FORMAT_VERSION, MAGIC, NUM_SLOTS, PRELUDE_LEN,
};
use slcf_core::plan::arena_len;

fn touch(m: &ModelFile<'_>) {
    let cfg = *m.config();
    let p = m.precision();
    assert_eq!(p, cfg.precision);
    assert_eq!(m.quant().is_some(), p == Precision::Int8);
    let mut acc = 0u64;
    for l in LAYERS {
        let s = cfg.conv(l);
        let w = match p {
            Precision::F32 => m.weights_f32(l).len(),
            Precision::F16 => m.weights_f16(l).len(),
            Precision::Int8 => m.weights_i8(l).len(),
        };
        assert_eq!(w, s.weight_len(), "{l:?} weights");
        let b = match p {
            Precision::Int8 => m.bias_i32(l).len(),
            _ => m.bias_f32(l).len(),
        };
        assert_eq!(b, s.cout, "{l:?} bias");
        if p == Precision::Int8 {
            assert_eq!(m.mult(l).len(), s.cout);
            assert_eq!(m.shift(l).len(), s.cout);
            acc += m.mult(l).iter().map(|&v| v as u64).sum::<u64>();
        }
        // The accessors of the other precisions are empty, never a panic.
        acc += (m.weights_f32(l).len() + m.weights_f16(l).len() + m.weights_i8(l).len()) as u64;
        acc += (m.bias_f32(l).len() + m.bias_i32(l).len()) as u64;
    }
    for level in 0..3 {
        let n = match p {
            Precision::Int8 => m.init_i8(level).len(),
            _ => m.init_f32(level).len(),
        };
        if level < 2 {
            assert_eq!(n, cfg.init_len(level), "init {level}");
        } else {
            assert_eq!(n, 0);
        }
        acc += (m.init_f32(level).len() + m.init_i8(level).len()) as u64;
    }
    if p == Precision::Int8 {
        assert!(!m.lut().is_empty());
    }
    acc += m.lut().len() as u64;
    for slot in 0..NUM_SLOTS + 1 {
        if let Some(id) = TensorId::from_slot(slot) {
            acc += m.tensor_bytes(id).len() as u64;
            let _ = id.to_string();
        }
    }
    for e in m.tensors() {
        acc += u64::from(e.len);
    }
    acc += m.header().tensors.len() as u64 + m.as_bytes().len() as u64;
    // What a consumer computes next from the configuration.
    acc += arena_len(&cfg) as u64;
    std::hint::black_box(acc);
}

fn check(data: &[u8]) {
    let buf = AlignedBytes::from_slice(data);
    match ModelFile::parse(buf.as_bytes()) {
        Ok(m) => touch(&m),
        Err(e) => {
            let _ = e.to_string();
        }
    }
}

fuzz_target!(|data: &[u8]| {
    check(data);
    // Repaired prelude and trailer: magic, version, file length and CRC made right.
    if data.len() >= PRELUDE_LEN + CRC_LEN {
        let mut v = data.to_vec();
        let n = v.len();
        v[..4].copy_from_slice(&MAGIC);
        v[4..6].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
        v[10..14].copy_from_slice(&(n as u32).to_le_bytes());
        let crc = CRC.checksum(&v[..n - CRC_LEN]);
        v[n - CRC_LEN..].copy_from_slice(&crc.to_le_bytes());
        check(&v);
    }
});
