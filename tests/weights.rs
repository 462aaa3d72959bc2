//! Loading weights: a file that lacks a tensor, holds an extra one, has one of the wrong shape,
//! or carries no or a bad configuration is refused with an error that names the problem.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use trigrasp::model::{Model, ModelError, WeightsFile, CONFIG_KEY};

fn golden_bytes() -> Vec<u8> {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/mbv2_noaspp/weights.safetensors");
    std::fs::read(path).expect("golden weights exist")
}

/// A tensor taken out of a file: name, dtype, shape, bytes.
type Owned = (String, Dtype, Vec<usize>, Vec<u8>);

/// Re-serialises the golden weights after `edit` changed the tensor list or the metadata.
fn rewrite(edit: impl FnOnce(&mut Vec<Owned>, &mut HashMap<String, String>)) -> Vec<u8> {
    let bytes = golden_bytes();
    let file = SafeTensors::deserialize(&bytes).unwrap();
    let (_, meta) = SafeTensors::read_metadata(&bytes).unwrap();
    let mut metadata = meta.metadata().clone().unwrap();
    let mut tensors: Vec<Owned> = file
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec()))
        .collect();
    edit(&mut tensors, &mut metadata);
    let views =
        tensors.iter().map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()));
    safetensors::serialize(views, &Some(metadata)).unwrap()
}

fn load(bytes: &[u8]) -> Result<Model, ModelError> {
    Model::from_file(WeightsFile::from_bytes(bytes)?)
}

#[test]
fn the_untouched_file_loads() {
    let model = load(&golden_bytes()).unwrap();
    assert!(model.network().parameters() > 100_000);
}

#[test]
fn a_missing_tensor_is_named() {
    let bytes = rewrite(|t, _| t.retain(|(name, ..)| name != "heads.angle.out.weight"));
    let err = load(&bytes).err().unwrap();
    assert!(matches!(&err, ModelError::MissingTensor(n) if n == "heads.angle.out.weight"), "{err}");
    assert!(err.to_string().contains("heads.angle.out.weight"));
}

#[test]
fn an_extra_tensor_is_named() {
    let bytes =
        rewrite(|t, _| t.push(("decoder.spare.weight".into(), Dtype::F32, vec![2], vec![0; 8])));
    let err = load(&bytes).err().unwrap();
    assert!(
        matches!(&err, ModelError::ExtraTensors(names) if names == &["decoder.spare.weight".to_string()]),
        "{err}"
    );
}

#[test]
fn a_misshaped_tensor_is_named_with_both_shapes() {
    let bytes = golden_bytes();
    let file = SafeTensors::deserialize(&bytes).unwrap();
    let bias = file.tensor("decoder.low_level.bias").unwrap();
    let data = bias.data()[..bias.data().len() - 2].to_vec(); // one f16 value fewer
    let shorter = vec![bias.shape()[0] - 1];
    let dtype = bias.dtype();
    let bytes = rewrite(|t, _| {
        t.retain(|(name, ..)| name != "decoder.low_level.bias");
        t.push(("decoder.low_level.bias".into(), dtype, shorter.clone(), data));
    });
    let err = load(&bytes).err().unwrap();
    match &err {
        ModelError::TensorShape { name, expected, actual } => {
            assert_eq!(name, "decoder.low_level.bias");
            assert_eq!(actual, &shorter);
            assert_eq!(expected[0], shorter[0] + 1);
        }
        other => panic!("unexpected error {other}"),
    }
}

#[test]
fn a_missing_or_invalid_configuration_is_refused() {
    let no_config = rewrite(|_, m| {
        m.remove(CONFIG_KEY);
    });
    assert!(
        matches!(load(&no_config).err().unwrap(), ModelError::Format(m) if m.contains(CONFIG_KEY))
    );
    let bad_rates = rewrite(|_, m| {
        let json = m[CONFIG_KEY]
            .replace("\"aspp_rates\": []", "\"aspp_rates\": [6, 12]")
            .replace("\"aspp_rates\":[]", "\"aspp_rates\":[6,12]");
        m.insert(CONFIG_KEY.into(), json);
    });
    assert!(
        matches!(load(&bad_rates).err().unwrap(), ModelError::Config(m) if m.contains("start with 1"))
    );
    assert!(matches!(load(b"not a safetensors file").err().unwrap(), ModelError::Format(_)));
}

/// Weights whose card says which test sets they held out: `trigrasp eval` refuses a split whose
/// test ids they were trained on, and with `--allow-trained-on-test` scores it marked as such.
#[test]
fn eval_refuses_weights_trained_on_the_test_ids() {
    let bytes = rewrite(|_, meta| {
        meta.insert(trigrasp::model::CARD_KEY.into(), r#"{"held_out": ["iw"]}"#.into());
    });
    let path = Path::new(env!("CARGO_TARGET_TMPDIR")).join("held-out-iw.safetensors");
    std::fs::write(&path, bytes).unwrap();
    let eval = |split: &str, extra: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_trigrasp"))
            .args(["eval", "--split", split, "--limit", "2", "--backend", "cpu", "--weights"])
            .arg(&path)
            .args(extra)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .output()
            .unwrap()
    };
    let clean = eval("iw", &[]);
    assert!(clean.status.success(), "{}", String::from_utf8_lossy(&clean.stderr));
    assert!(!String::from_utf8_lossy(&clean.stdout).contains("WARNING"));
    let refused = eval("ow", &[]);
    assert!(!refused.status.success());
    let why = String::from_utf8_lossy(&refused.stderr);
    assert!(why.contains("trained on the ow split's test ids") && why.contains("iw"), "{why}");
    let allowed = eval("ow", &["--allow-trained-on-test"]);
    assert!(allowed.status.success(), "{}", String::from_utf8_lossy(&allowed.stderr));
    assert!(String::from_utf8_lossy(&allowed.stdout).contains("WARNING: trained on these test ids"));
}
