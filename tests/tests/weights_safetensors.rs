//! Weights in and out: `slcf export --format safetensors` then `slcf import` of the
//! shipped float model gives back the same file, and the same labels on two real frames with the
//! state carried; malformed safetensors files are typed errors naming the tensor or key.
//!
//! The round trip works for any valid float model file in `models/` (nothing here knows its
//! values); the malformed files are built from the shipped model's own export.

use std::collections::HashMap;

use safetensors::tensor::{Dtype, TensorView};
use slcf_core::config::{Config, Precision, SLCF_S, SLCF_T};
use slcf_core::graph::Engine;
use slcf_core::model::{AlignedBytes, ModelFile};
use slcf_core::plan::arena_len;
use slcf_host::frames::SequenceInputs;
use slcf_host::kitti::Dataset;
use slcf_host::weights::{self, ImportError};

fn shipped() -> AlignedBytes {
    let path = slcf_tests::shipped_model("slcf-s.f32.slcf");
    AlignedBytes::from_slice(&std::fs::read(&path).unwrap())
}

/// The shipped model's export, as (name, shape, f32 values) in file order, and its metadata.
type Tensors = Vec<(String, Vec<usize>, Vec<f32>)>;

fn exported() -> (Vec<u8>, Tensors, HashMap<String, String>) {
    let bytes = shipped();
    let model = ModelFile::parse(&bytes).unwrap();
    let st = weights::export(&model).unwrap();
    let parsed = safetensors::SafeTensors::deserialize(&st).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&st).unwrap();
    let meta = meta.metadata().clone().unwrap();
    let tensors = weights::float_tensors()
        .map(|id| {
            let name = weights::tensor_name(id).unwrap();
            let v = parsed.tensor(&name).unwrap();
            let vals = v
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                .collect();
            (name, v.shape().to_vec(), vals)
        })
        .collect();
    (st, tensors, meta)
}

/// Serializes `tensors` (f32 unless `dtype_of` says otherwise: then the values are written as
/// that dtype's bytes) with `meta`.
fn build(tensors: &Tensors, meta: &HashMap<String, String>, f16_tensor: Option<&str>) -> Vec<u8> {
    let data: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|(n, s, v)| {
            if f16_tensor == Some(n.as_str()) {
                let b = v
                    .iter()
                    .flat_map(|x| half::f16::from_f32(*x).to_le_bytes())
                    .collect();
                (n.clone(), Dtype::F16, s.clone(), b)
            } else {
                let b = v.iter().flat_map(|x| x.to_le_bytes()).collect();
                (n.clone(), Dtype::F32, s.clone(), b)
            }
        })
        .collect();
    let views: Vec<(String, TensorView<'_>)> = data
        .iter()
        .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    safetensors::serialize(views, Some(meta.clone())).unwrap()
}

fn f32_s() -> Config {
    Config {
        precision: Precision::F32,
        ..SLCF_S
    }
}

#[test]
fn round_trip_of_the_shipped_model_is_byte_identical_and_labels_equal_on_two_real_frames() {
    let orig = shipped();
    let (st, _, meta) = exported();
    assert_eq!(meta.get("format").map(String::as_str), Some("slcf"));
    let back = weights::import(&st, &SLCF_S).unwrap();
    assert!(
        back.as_slice() == orig.as_bytes(),
        "export -> import changed the model file"
    );
    println!("round trip: {} bytes, identical", back.len());

    let Some(root) = slcf_tests::kitti_root() else {
        return;
    };
    let back = AlignedBytes::from_slice(&back);
    let (a, b) = (
        ModelFile::parse(&orig).unwrap(),
        ModelFile::parse(&back).unwrap(),
    );
    let cfg = *a.config();
    let data = Dataset::open(&root).unwrap();
    let seq = SequenceInputs::open(&data, "09").unwrap();
    let (mut ar_a, mut ar_b) = (vec![0u8; arena_len(&cfg)], vec![0u8; arena_len(&cfg)]);
    let mut ea = Engine::new(&a, &mut ar_a, &seq.camera).unwrap();
    let mut eb = Engine::new(&b, &mut ar_b, &seq.camera).unwrap();
    for f in 0..2u32 {
        let fd = seq.load(&cfg, f).unwrap();
        let la = ea.step(&fd.inputs(f == 0)).unwrap().to_vec();
        let lb = eb.step(&fd.inputs(f == 0)).unwrap();
        assert!(la.as_slice() == lb, "frame {f}: labels differ");
        let occupied = la.iter().filter(|&&c| c != 0).count();
        println!(
            "frame {f}: {} labels identical ({occupied} occupied)",
            la.len()
        );
    }
}

#[test]
fn int8_models_are_not_exported() {
    let path = slcf_tests::shipped_model("slcf-s.int8.slcf");
    let bytes = AlignedBytes::from_slice(&std::fs::read(path).unwrap());
    let model = ModelFile::parse(&bytes).unwrap();
    assert!(matches!(
        weights::export(&model),
        Err(weights::ExportError::NotFloat(Precision::Int8))
    ));
}

/// Every malformed file is rejected with its own typed error naming the tensor or key.
#[test]
fn malformed_files_are_typed_errors_naming_the_tensor() {
    let (st, tensors, meta) = exported();
    let base = f32_s();
    let import = |bytes: &[u8]| weights::import(bytes, &base).unwrap_err();

    // 1. Wrong shape: e1's weight with its kd and kw swapped for a 1x9 kernel.
    let mut t = tensors.clone();
    let e1 = t.iter_mut().find(|(n, _, _)| n == "e1.weight").unwrap();
    let want = e1.1.clone();
    e1.1 = vec![want[0], want[1], 1, 3, 9];
    let e = import(&build(&t, &meta, None));
    assert_eq!(
        e,
        ImportError::Shape {
            tensor: "e1.weight".into(),
            expected: want.clone(),
            got: vec![want[0], want[1], 1, 3, 9]
        }
    );
    println!("wrong shape: {e}");

    // 2. Missing tensor.
    let t: Tensors = tensors
        .iter()
        .filter(|(n, _, _)| n != "hd.bias")
        .cloned()
        .collect();
    let e = import(&build(&t, &meta, None));
    assert!(
        matches!(&e, ImportError::Missing { tensor, .. } if tensor == "hd.bias"),
        "{e:?}"
    );
    println!("missing tensor: {e}");

    // 3. Wrong dtype: f16 instead of f32.
    let e = import(&build(&tensors, &meta, Some("cls.weight")));
    assert_eq!(
        e,
        ImportError::Dtype {
            tensor: "cls.weight".into(),
            got: "F16".into()
        }
    );
    println!("wrong dtype: {e}");

    // 4. Truncated header: the file cut in the middle of its JSON header.
    let n = u64::from_le_bytes(st[..8].try_into().unwrap()) as usize;
    let e = import(&st[..8 + n / 2]);
    assert!(matches!(e, ImportError::Format { .. }), "{e:?}");
    println!("truncated header: {e}");

    // 5. Truncated data: the file cut 10 bytes short, inside the last tensor's data.
    let e = import(&st[..st.len() - 10]);
    let last = safetensors::SafeTensors::deserialize(&st)
        .unwrap()
        .iter()
        .max_by_key(|(_, v)| v.data().as_ptr() as usize)
        .map(|(n, _)| n.to_string())
        .unwrap();
    assert!(
        matches!(&e, ImportError::Truncated { tensor, needed, got } if *tensor == last && needed - got == 10),
        "{e:?}"
    );
    println!("truncated data: {e}");

    // 6. A tensor of another network (a typo, or an extra buffer such as batch-norm stats).
    let mut t = tensors.clone();
    t.push(("e1.running_mean".into(), vec![8], vec![0.0; 8]));
    let e = import(&build(&t, &meta, None));
    assert_eq!(
        e,
        ImportError::Unknown {
            tensor: "e1.running_mean".into()
        }
    );
    println!("unknown tensor: {e}");

    // 7. A NaN in a weight.
    let mut t = tensors.clone();
    let d2 = t.iter_mut().find(|(n, _, _)| n == "d2.weight").unwrap();
    d2.2[17] = f32::NAN;
    let e = import(&build(&t, &meta, None));
    assert_eq!(
        e,
        ImportError::NonFinite {
            tensor: "d2.weight".into(),
            index: 17
        }
    );
    println!("non-finite weight: {e}");

    // 8. Metadata of another configuration (SLCF-T's file imported as SLCF-S).
    let mut m = meta.clone();
    m.insert("ch".into(), "4,8,16".into());
    let e = import(&build(&tensors, &m, None));
    assert!(
        matches!(&e, ImportError::Metadata { key, .. } if key == "ch"),
        "{e:?}"
    );
    println!("config mismatch: {e}");

    // 9. A GDP sigma that is not a valid configuration value.
    let mut m = meta.clone();
    m.insert("sigma_m".into(), "-1".into());
    let e = import(&build(&tensors, &m, None));
    assert!(matches!(e, ImportError::Config(_)), "{e:?}");
    println!("bad sigma: {e}");

    // 10. A header length far beyond the file.
    let mut bad = st.clone();
    bad[..8].copy_from_slice(&(1u64 << 40).to_le_bytes());
    let e = import(&bad);
    assert!(matches!(e, ImportError::Format { .. }), "{e:?}");
    println!("header length: {e}");

    // 11. Not even the 8-byte length prefix.
    let e = import(&st[..5]);
    assert!(matches!(e, ImportError::Format { .. }), "{e:?}");
    println!("too short: {e}");
}

/// A file without slcf's metadata (as `safetensors.torch.save_file(model.state_dict())` writes
/// it) imports with the command line's configuration; the GDP sigma of the metadata is honoured.
#[test]
fn metadata_is_optional_and_sigma_travels() {
    let (_, tensors, meta) = exported();
    let plain = build(&tensors, &HashMap::new(), None);
    // Without metadata the init variant is the command line configuration's: give the shipped
    // model's own.
    let orig = shipped();
    let cfg = Config {
        init: ModelFile::parse(&orig).unwrap().config().init,
        ..f32_s()
    };
    let bytes = weights::import(&plain, &cfg).unwrap();
    let m = ModelFile::parse(&AlignedBytes::from_slice(&bytes)).map(|m| *m.config());
    assert_eq!(m.map(|c| c.sigma_m), Ok(SLCF_S.sigma_m));
    let mut m2 = meta.clone();
    m2.insert("sigma_m".into(), "2.5".into());
    let bytes = weights::import(&build(&tensors, &m2, None), &SLCF_S).unwrap();
    let a = AlignedBytes::from_slice(&bytes);
    assert_eq!(ModelFile::parse(&a).unwrap().config().sigma_m, 2.5);
    // SLCF-T shapes are checked too.
    assert!(matches!(
        weights::import(&plain, &SLCF_T),
        Err(ImportError::Shape { .. })
    ));
}
