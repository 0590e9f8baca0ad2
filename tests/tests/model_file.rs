//! The `.slcf` model file: bit-exact round trips (f32, f16, int8), every malformed variant with
//! its typed error, and property tests that the parser never panics on random input.
use std::collections::HashMap;

use proptest::prelude::*;
use slcf_core::config::{Config, ConfigError, LayerId, Precision, LAYERS, SLCF_S, SLCF_T};
use slcf_core::model::writer::{ModelWriter, TensorData, WriteError};
use slcf_core::model::{
    align16, required_tensors, ActId, AlignedBytes, Dtype, ModelError, ModelFile, QuantField,
    QuantParams, TensorId, CRC, FORMAT_VERSION, MAX_HEADER_LEN, PRELUDE_LEN,
};

// Deterministic pseudo-random bits.
use slcf_tests::SplitMix64 as Bits;

/// The tensors of a file as owned values, for writing and comparing.
#[derive(Clone, Debug)]
enum Owned {
    F32(Vec<f32>),
    F16(Vec<half::f16>),
    I8(Vec<i8>),
    I32(Vec<i32>),
    U16(Vec<u16>),
}

impl Owned {
    fn data(&self) -> TensorData<'_> {
        match self {
            Owned::F32(v) => TensorData::F32(v),
            Owned::F16(v) => TensorData::F16(v),
            Owned::I8(v) => TensorData::I8(v),
            Owned::I32(v) => TensorData::I32(v),
            Owned::U16(v) => TensorData::U16(v),
        }
    }
}

/// Random content for `id` of `dtype` and `len` elements; multipliers and shifts in range.
fn random_tensor(bits: &mut Bits, id: TensorId, dtype: Dtype, len: usize) -> Owned {
    match (id, dtype) {
        (TensorId::Mult(_), _) => {
            Owned::I32((0..len).map(|_| (bits.next_u64() >> 33) as i32).collect())
        }
        (TensorId::Shift(_), _) => Owned::I32(
            (0..len)
                .map(|_| (bits.next_u64() % 63) as i32 - 31)
                .collect(),
        ),
        // Arbitrary bit patterns (NaNs and infinities included) must survive bit for bit.
        (_, Dtype::F32) => Owned::F32(
            (0..len)
                .map(|_| f32::from_bits(bits.next_u64() as u32))
                .collect(),
        ),
        (_, Dtype::F16) => Owned::F16(
            (0..len)
                .map(|_| half::f16::from_bits(bits.next_u64() as u16))
                .collect(),
        ),
        (_, Dtype::I8) => Owned::I8((0..len).map(|_| bits.next_u64() as i8).collect()),
        (_, Dtype::I32) => Owned::I32((0..len).map(|_| bits.next_u64() as i32).collect()),
        (_, Dtype::U16) => Owned::U16((0..len).map(|_| bits.next_u64() as u16).collect()),
    }
}

/// A complete, valid set of tensors for `cfg` in file order (the LUT has 64 entries).
fn tensors(cfg: &Config, seed: u64) -> Vec<(TensorId, Owned)> {
    let mut bits = Bits(seed);
    required_tensors(cfg.precision)
        .map(|id| {
            let dtype = id.dtype_in(cfg.precision).unwrap();
            let len = id.expected_len(cfg).unwrap_or(64);
            (id, random_tensor(&mut bits, id, dtype, len))
        })
        .collect()
}

fn quant_for(cfg: &Config) -> Option<QuantParams> {
    (cfg.precision == Precision::Int8).then(|| {
        let mut q = QuantParams::neutral();
        for (i, a) in q.act.iter_mut().enumerate().skip(1) {
            a.scale = 0.01 * (i as f32 + 1.0);
            a.zero_point = i as i32 - 9;
        }
        q.add2.a_shift = 3;
        q.gdp.no_prior_q15 = 16384;
        q
    })
}

fn writer(cfg: Config, ts: &[(TensorId, Owned)]) -> ModelWriter {
    let mut w = ModelWriter::new(cfg, quant_for(&cfg));
    for (id, t) in ts {
        w.add(*id, t.data());
    }
    w
}

fn f32_t() -> Config {
    Config {
        precision: Precision::F32,
        ..SLCF_T
    }
}

fn int8_t() -> Config {
    SLCF_T
}

fn valid(cfg: Config) -> Vec<u8> {
    writer(cfg, &tensors(&cfg, 7)).finish().unwrap()
}

fn parse(bytes: &[u8]) -> Result<(), ModelError> {
    let a = AlignedBytes::from_slice(bytes);
    ModelFile::parse(&a).map(|_| ())
}

fn read_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}

/// Rewrites the trailing CRC so that a deliberate edit reaches the later checks.
fn fix_crc(b: &mut [u8]) {
    let n = b.len();
    let c = CRC.checksum(&b[..n - 4]);
    b[n - 4..].copy_from_slice(&c.to_le_bytes());
}

fn check_round_trip(cfg: Config, seed: u64) {
    let ts = tensors(&cfg, seed);
    let bytes = writer(cfg, &ts).finish().unwrap();
    let a = AlignedBytes::from_slice(&bytes);
    let m = ModelFile::parse(&a).unwrap();
    assert_eq!(m.config(), &cfg);
    assert_eq!(m.quant().copied(), quant_for(&cfg));
    assert_eq!(m.tensors().len(), ts.len());
    let by_id: HashMap<String, &Owned> = ts.iter().map(|(id, t)| (id.to_string(), t)).collect();
    for (id, t) in &ts {
        let expect_bytes: Vec<u8> = t.data().to_le_bytes();
        assert_eq!(m.tensor_bytes(*id), &expect_bytes[..], "{id}");
    }
    for l in LAYERS {
        let w = by_id[&TensorId::Weight(l).to_string()];
        let b = by_id[&TensorId::Bias(l).to_string()];
        match (w, b) {
            (Owned::F32(w), Owned::F32(b)) => {
                assert_eq!(bits32(m.weights_f32(l)), bits32(w));
                assert_eq!(bits32(m.bias_f32(l)), bits32(b));
                assert!(m.weights_i8(l).is_empty() && m.mult(l).is_empty());
            }
            (Owned::F16(w), Owned::F32(b)) => {
                assert_eq!(bits16(m.weights_f16(l)), bits16(w));
                assert_eq!(bits32(m.bias_f32(l)), bits32(b));
                assert!(m.weights_f32(l).is_empty());
            }
            (Owned::I8(w), Owned::I32(b)) => {
                assert_eq!(m.weights_i8(l), &w[..]);
                assert_eq!(m.bias_i32(l), &b[..]);
                let Owned::I32(mm) = by_id[&TensorId::Mult(l).to_string()] else {
                    panic!()
                };
                let Owned::I32(ss) = by_id[&TensorId::Shift(l).to_string()] else {
                    panic!()
                };
                assert_eq!(m.mult(l), &mm[..]);
                assert_eq!(m.shift(l), &ss[..]);
                assert!(m.bias_f32(l).is_empty());
            }
            other => panic!("unexpected dtypes {other:?}"),
        }
    }
    for (level, id) in [(0, TensorId::H1Init), (1, TensorId::H2Init)] {
        match by_id[&id.to_string()] {
            Owned::F32(v) => assert_eq!(bits32(m.init_f32(level)), bits32(v)),
            Owned::I8(v) => assert_eq!(m.init_i8(level), &v[..]),
            other => panic!("{other:?}"),
        }
    }
    match by_id.get("gdp.lut") {
        Some(Owned::U16(v)) => assert_eq!(m.lut(), &v[..]),
        None => assert!(m.lut().is_empty()),
        other => panic!("{other:?}"),
    }
}

fn bits32(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn bits16(v: &[half::f16]) -> Vec<u16> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn f32_round_trip_is_bit_exact() {
    check_round_trip(f32_t(), 1);
    check_round_trip(
        Config {
            precision: Precision::F32,
            ..SLCF_S
        },
        2,
    );
}

#[test]
fn f16_round_trip_is_bit_exact() {
    check_round_trip(
        Config {
            precision: Precision::F16,
            ..SLCF_T
        },
        3,
    );
}

#[test]
fn int8_round_trip_is_bit_exact() {
    check_round_trip(int8_t(), 4);
    check_round_trip(SLCF_S, 5);
}

/// Layout facts of a valid file used to aim the truncations.
struct Layout {
    header_len: usize,
    data_start: usize,
    file_len: usize,
    tensors: Vec<(TensorId, usize, usize)>,
}

fn layout(bytes: &[u8]) -> Layout {
    let a = AlignedBytes::from_slice(bytes);
    let m = ModelFile::parse(&a).unwrap();
    let header_len = read_u32(bytes, 6) as usize;
    Layout {
        header_len,
        data_start: align16(PRELUDE_LEN + header_len),
        file_len: read_u32(bytes, 10) as usize,
        tensors: m
            .tensors()
            .iter()
            .map(|e| (e.id, e.offset as usize, e.len as usize * e.dtype.size()))
            .collect(),
    }
}

#[test]
fn truncation_at_every_boundary_is_typed() {
    let mut padding_cut = false;
    for cfg in [
        f32_t(),
        int8_t(),
        Config {
            precision: Precision::F16,
            ..SLCF_T
        },
    ] {
        let f = valid(cfg);
        let l = layout(&f);
        assert_eq!(l.file_len, f.len());
        let full = |got| ModelError::Truncated {
            needed: f.len(),
            got,
        };
        let mut cuts: Vec<(usize, ModelError)> = vec![
            (0, ModelError::Truncated { needed: 4, got: 0 }),
            (2, ModelError::Truncated { needed: 4, got: 2 }), // inside the magic
            (5, ModelError::Truncated { needed: 6, got: 5 }), // inside the version
            (
                8,
                ModelError::Truncated {
                    needed: PRELUDE_LEN,
                    got: 8,
                },
            ), // inside header_len
            (
                12,
                ModelError::Truncated {
                    needed: PRELUDE_LEN,
                    got: 12,
                },
            ), // inside file_len
            (PRELUDE_LEN, full(PRELUDE_LEN)),
            (
                PRELUDE_LEN + l.header_len / 2,
                full(PRELUDE_LEN + l.header_len / 2),
            ),
            (PRELUDE_LEN + l.header_len, full(PRELUDE_LEN + l.header_len)),
            (f.len() - 2, full(f.len() - 2)), // inside the CRC
            (f.len() - 1, full(f.len() - 1)),
        ];
        if l.data_start > PRELUDE_LEN + l.header_len + 1 {
            let inside_pad = PRELUDE_LEN + l.header_len + 1;
            cuts.push((inside_pad, full(inside_pad)));
            padding_cut = true;
        }
        for &(_, off, n) in &l.tensors {
            cuts.push((off, full(off)));
            cuts.push((off + n / 2, full(off + n / 2)));
            cuts.push((off + n - 1, full(off + n - 1)));
        }
        assert!(cuts.len() > 3 * l.tensors.len() + 9);
        for (cut, want) in cuts {
            assert_eq!(parse(&f[..cut]), Err(want), "cut at {cut} of {}", f.len());
        }
    }
    assert!(
        padding_cut,
        "no file with a header padding of 2+ bytes: pick other configs"
    );
}

#[test]
fn flipped_bytes_are_typed() {
    let f = valid(int8_t());
    let l = layout(&f);
    let flip = |at: usize, mask: u8| {
        let mut g = f.clone();
        g[at] ^= mask;
        parse(&g)
    };
    assert_eq!(flip(0, 0x01), Err(ModelError::BadMagic));
    assert_eq!(flip(3, 0x80), Err(ModelError::BadMagic));
    assert_eq!(
        flip(4, 0x02),
        Err(ModelError::UnsupportedVersion {
            found: FORMAT_VERSION ^ 2
        })
    );
    assert_eq!(
        flip(5, 0x01),
        Err(ModelError::UnsupportedVersion {
            found: FORMAT_VERSION ^ 0x100
        })
    );
    let stored = read_u32(&f, f.len() - 4);
    let is_crc = |r: Result<(), ModelError>| matches!(r, Err(ModelError::CrcMismatch { stored: s, computed: c }) if s == stored && c != stored);
    // Every byte of the header body, the padding and a sample of every tensor.
    for at in PRELUDE_LEN..l.data_start {
        assert!(is_crc(flip(at, 0x10)), "header/padding byte {at}");
    }
    for &(id, off, n) in &l.tensors {
        for at in [off, off + n / 2, off + n - 1] {
            assert!(is_crc(flip(at, 0x01)), "{id} byte {at}");
        }
    }
    // The CRC itself.
    let n = f.len();
    let r = flip(n - 1, 0xFF);
    assert_eq!(
        r,
        Err(ModelError::CrcMismatch {
            stored: stored ^ 0xFF00_0000,
            computed: stored
        }),
        "{r:?}"
    );
}

#[test]
fn bad_lengths_in_the_prelude_are_typed() {
    let f = valid(f32_t());
    let with = |at: usize, v: u32| {
        let mut g = f.clone();
        g[at..at + 4].copy_from_slice(&v.to_le_bytes());
        g
    };
    let big = (MAX_HEADER_LEN + 1) as u32;
    assert_eq!(
        parse(&with(6, big)),
        Err(ModelError::BadLayout {
            header_len: big,
            file_len: f.len() as u32
        })
    );
    assert_eq!(
        parse(&with(10, 20)),
        Err(ModelError::BadLayout {
            header_len: read_u32(&f, 6),
            file_len: 20
        })
    );
    let longer = f.len() as u32 + 1;
    assert_eq!(
        parse(&with(10, longer)),
        Err(ModelError::Truncated {
            needed: f.len() + 1,
            got: f.len()
        })
    );
    let mut g = f.clone();
    g.push(0);
    assert_eq!(
        parse(&g),
        Err(ModelError::TrailingBytes {
            expected: f.len(),
            got: f.len() + 1
        })
    );
    // Header length one short (header cut) or one long (a stray byte): valid CRC, bad header.
    let hl = read_u32(&f, 6);
    for h in [hl - 1, hl + 1] {
        let mut g = with(6, h);
        fix_crc(&mut g);
        assert_eq!(parse(&g), Err(ModelError::HeaderDecode), "header_len {h}");
    }
    // Garbage header with a valid CRC.
    let mut g = f.clone();
    for b in &mut g[PRELUDE_LEN..PRELUDE_LEN + hl as usize] {
        *b = 0xFF;
    }
    fix_crc(&mut g);
    assert_eq!(parse(&g), Err(ModelError::HeaderDecode));
}

fn without(ts: &[(TensorId, Owned)], id: TensorId) -> Vec<(TensorId, Owned)> {
    ts.iter().filter(|(i, _)| *i != id).cloned().collect()
}

fn unvalidated(cfg: Config, ts: &[(TensorId, Owned)]) -> Vec<u8> {
    writer(cfg, ts).finish_unvalidated().unwrap()
}

#[test]
fn content_errors_are_typed() {
    let cfg = f32_t();
    let ts = tensors(&cfg, 11);
    let e1 = TensorId::Weight(LayerId::E1);
    let n_e1 = cfg.conv(LayerId::E1).weight_len();

    // Shape mismatch: one weight short, with a correct CRC.
    let mut short = ts.clone();
    short.iter_mut().find(|(i, _)| *i == e1).unwrap().1 = Owned::F32(vec![0.0; n_e1 - 1]);
    assert_eq!(
        parse(&unvalidated(cfg, &short)),
        Err(ModelError::ShapeMismatch {
            tensor: e1,
            expected: n_e1,
            found: n_e1 - 1
        })
    );
    // The validating writer reports the same error.
    assert_eq!(
        writer(cfg, &short).finish(),
        Err(WriteError::Invalid(ModelError::ShapeMismatch {
            tensor: e1,
            expected: n_e1,
            found: n_e1 - 1
        }))
    );
    // Missing tensor.
    assert_eq!(
        parse(&unvalidated(cfg, &without(&ts, TensorId::H2Init))),
        Err(ModelError::MissingTensor {
            tensor: TensorId::H2Init
        })
    );
    // Wrong dtype: f16 weights in an f32 file.
    let c0 = TensorId::Weight(LayerId::C0);
    let mut wrong = ts.clone();
    let n_c0 = cfg.conv(LayerId::C0).weight_len();
    wrong.iter_mut().find(|(i, _)| *i == c0).unwrap().1 = Owned::F16(vec![half::f16::ZERO; n_c0]);
    assert_eq!(
        parse(&unvalidated(cfg, &wrong)),
        Err(ModelError::WrongDtype {
            tensor: c0,
            expected: Dtype::F32,
            found: Dtype::F16
        })
    );
    // Duplicate tensor.
    let mut dup = ts.clone();
    dup.push(ts[0].clone());
    assert_eq!(
        parse(&unvalidated(cfg, &dup)),
        Err(ModelError::DuplicateTensor { tensor: ts[0].0 })
    );
    // An int8-only tensor in a float file.
    let mut extra = ts.clone();
    extra.push((TensorId::Mult(LayerId::Cls), Owned::I32(vec![1; 20])));
    assert_eq!(
        parse(&unvalidated(cfg, &extra)),
        Err(ModelError::UnexpectedTensor {
            tensor: TensorId::Mult(LayerId::Cls)
        })
    );
    // Quantization parameters in a float file, none in an int8 file.
    let mut w = ModelWriter::new(cfg, Some(QuantParams::neutral()));
    for (id, t) in &ts {
        w.add(*id, t.data());
    }
    assert_eq!(
        parse(&w.finish_unvalidated().unwrap()),
        Err(ModelError::UnexpectedQuant)
    );
    let icfg = int8_t();
    let mut w = ModelWriter::new(icfg, None);
    for (id, t) in &tensors(&icfg, 12) {
        w.add(*id, t.data());
    }
    assert_eq!(
        parse(&w.finish_unvalidated().unwrap()),
        Err(ModelError::MissingQuant)
    );
    // Invalid configuration.
    let bad = Config { l1_scale: 3, ..cfg };
    assert_eq!(
        parse(&unvalidated(bad, &ts)),
        Err(ModelError::BadConfig(ConfigError::BadScale))
    );
}

#[test]
fn int8_value_errors_are_typed() {
    let cfg = int8_t();
    let ts = tensors(&cfg, 13);
    // A zero point out of range.
    let mut q = quant_for(&cfg).unwrap();
    q.act[ActId::E1.index()].zero_point = 200;
    let mut w = ModelWriter::new(cfg, Some(q));
    for (id, t) in &ts {
        w.add(*id, t.data());
    }
    assert_eq!(
        parse(&w.finish_unvalidated().unwrap()),
        Err(ModelError::BadQuant(QuantField::ZeroPoint(ActId::E1)))
    );
    // A per-channel shift out of range, and a negative multiplier.
    let s = TensorId::Shift(LayerId::D1);
    let mut bad = ts.clone();
    let n = cfg.conv(LayerId::D1).cout;
    let mut v = vec![0i32; n];
    v[n - 1] = 40;
    bad.iter_mut().find(|(i, _)| *i == s).unwrap().1 = Owned::I32(v);
    assert_eq!(
        parse(&unvalidated(cfg, &bad)),
        Err(ModelError::BadChannelQuant {
            tensor: s,
            channel: n - 1
        })
    );
    let m = TensorId::Mult(LayerId::Hd);
    let mut bad = ts.clone();
    let n = cfg.conv(LayerId::Hd).cout;
    bad.iter_mut().find(|(i, _)| *i == m).unwrap().1 = Owned::I32(vec![-5; n]);
    assert_eq!(
        parse(&unvalidated(cfg, &bad)),
        Err(ModelError::BadChannelQuant {
            tensor: m,
            channel: 0
        })
    );
    // An empty LUT.
    let mut bad = ts.clone();
    bad.iter_mut()
        .find(|(i, _)| *i == TensorId::GdpLut)
        .unwrap()
        .1 = Owned::U16(vec![]);
    assert_eq!(
        parse(&unvalidated(cfg, &bad)),
        Err(ModelError::ShapeMismatch {
            tensor: TensorId::GdpLut,
            expected: 1,
            found: 0
        })
    );
}

#[test]
fn lying_tensor_tables_are_typed() {
    let cfg = f32_t();
    let ts = tensors(&cfg, 17);
    let w = writer(cfg, &ts);
    let f = w.finish().unwrap();
    let file_len = f.len() as u32;
    let first = ts[0].0;
    let second = ts[1].0;
    let tamper = |edit: &dyn Fn(&mut slcf_core::model::Header)| {
        parse(&w.finish_tampered(|h| edit(h)).unwrap())
    };
    // Past the end of the data section (into the CRC).
    assert_eq!(
        tamper(&|h| h.tensors.as_mut_slice()[0].offset = file_len & !15),
        Err(ModelError::TensorOutOfBounds { tensor: first })
    );
    // Before the data section (over the header).
    assert_eq!(
        tamper(&|h| h.tensors.as_mut_slice()[0].offset = 0),
        Err(ModelError::TensorOutOfBounds { tensor: first })
    );
    // Offset not a multiple of 16.
    assert_eq!(
        tamper(&|h| h.tensors.as_mut_slice()[1].offset += 4),
        Err(ModelError::Misaligned { tensor: second })
    );
    // Two tensors on the same bytes.
    assert_eq!(
        tamper(&|h| {
            let o = h.tensors.as_slice()[0].offset;
            h.tensors.as_mut_slice()[1].offset = o;
        }),
        Err(ModelError::Overlap {
            a: first,
            b: second
        })
    );
    // An element count that overflows the address space is a shape error, never a panic.
    assert_eq!(
        tamper(&|h| h.tensors.as_mut_slice()[0].len = u32::MAX),
        Err(ModelError::ShapeMismatch {
            tensor: first,
            expected: first.expected_len(&cfg).unwrap(),
            found: u32::MAX as usize
        })
    );
    // The untampered hook output equals finish().
    assert_eq!(w.finish_tampered(|_| {}).unwrap(), f);
}

#[test]
fn misaligned_buffer_is_typed() {
    for cfg in [f32_t(), int8_t()] {
        let f = valid(cfg);
        let mut v = vec![0u8; 1];
        v.extend_from_slice(&f);
        let a = AlignedBytes::from_slice(&v);
        let r = ModelFile::parse(&a[1..]);
        // The first tensor whose dtype needs more than byte alignment.
        let first_wide = ModelFile::parse(&AlignedBytes::from_slice(&f))
            .unwrap()
            .tensors()
            .iter()
            .find(|e| e.dtype.align() > 1)
            .unwrap()
            .id;
        assert_eq!(r.err(), Some(ModelError::Misaligned { tensor: first_wide }));
    }
}

fn exercise(m: &ModelFile<'_>) -> usize {
    let mut n = m.lut().len() + m.init_f32(0).len() + m.init_i8(1).len() + m.init_f32(9).len();
    for l in LAYERS {
        n += m.weights_f32(l).len() + m.weights_f16(l).len() + m.weights_i8(l).len();
        n += m.bias_f32(l).len() + m.bias_i32(l).len() + m.mult(l).len() + m.shift(l).len();
    }
    n
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..4096)) {
        let _ = parse(&bytes);
        // With a valid prelude so that the length and CRC checks are reached.
        let mut g = b"SLCF\x01\x00".to_vec();
        g.extend_from_slice(&bytes);
        let _ = parse(&g);
    }

    #[test]
    fn mutated_files_never_panic(
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in any::<prop::sample::Index>(),
        do_cut in any::<bool>(),
        recrc in any::<bool>(),
    ) {
        let base = valid(int8_t());
        let mut g = base.clone();
        for (i, b) in &edits {
            let at = i.index(g.len());
            g[at] = *b;
        }
        if recrc {
            // Valid CRC: the mutation reaches the header decoder and the content checks.
            fix_crc(&mut g);
        }
        if do_cut {
            g.truncate(cut.index(g.len()));
        }
        let a = AlignedBytes::from_slice(&g);
        if let Ok(m) = ModelFile::parse(&a) {
            // Whatever passed validation must be fully readable.
            prop_assert!(exercise(&m) > 0);
        }
    }

    #[test]
    fn mutated_headers_never_panic(
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..4),
    ) {
        // Mutations confined to the header body, CRC fixed: exercises decoding and validation.
        let base = valid(int8_t());
        let hl = read_u32(&base, 6) as usize;
        let mut g = base.clone();
        for (i, b) in &edits {
            g[PRELUDE_LEN + i.index(hl)] = *b;
        }
        fix_crc(&mut g);
        let a = AlignedBytes::from_slice(&g);
        if let Ok(m) = ModelFile::parse(&a) {
            prop_assert!(exercise(&m) > 0);
        }
    }
}

#[test]
fn equalization_factors_are_optional_int8_extras() {
    let cfg = int8_t();
    let mut ts = tensors(&cfg, 5);
    assert!(ts
        .iter()
        .all(|(id, _)| !matches!(id, TensorId::Equalization(_))));
    let hd = LayerId::Hd;
    let n = cfg.conv(hd).cout;
    let f: Vec<f32> = (0..n).map(|i| 1.0 + i as f32).collect();
    ts.push((TensorId::Equalization(hd), Owned::F32(f.clone())));
    let bytes = AlignedBytes::from_slice(&writer(cfg, &ts).finish().unwrap());
    let m = ModelFile::parse(&bytes).unwrap();
    assert_eq!(m.equalization(hd), Some(&f[..]));
    assert_eq!(m.equalization(LayerId::E1), None);
    // Without them the file is just as valid.
    let plain = AlignedBytes::from_slice(&valid(cfg));
    assert_eq!(ModelFile::parse(&plain).unwrap().equalization(hd), None);
    // One factor per output channel.
    let mut short = ts.clone();
    if let Some(last) = short.last_mut() {
        last.1 = Owned::F32(vec![1.0; n - 1]);
    }
    assert_eq!(
        parse(&unvalidated(cfg, &short)),
        Err(ModelError::ShapeMismatch {
            tensor: TensorId::Equalization(hd),
            expected: n,
            found: n - 1
        })
    );
    // Float files do not carry them.
    let fcfg = f32_t();
    let mut fts = tensors(&fcfg, 5);
    fts.push((TensorId::Equalization(hd), Owned::F32(f)));
    assert_eq!(
        parse(&unvalidated(fcfg, &fts)),
        Err(ModelError::UnexpectedTensor {
            tensor: TensorId::Equalization(hd)
        })
    );
}
