//! train: weights and checkpoints as safetensors. Reads and writes `model.safetensors` (the PyTorch peer's
//! state dict: same names, shapes and dtypes, loadable with `safetensors.torch.load_file` + `load_state_dict`)
//! and `checkpoint.safetensors` (the weights plus Adam's moments, the fit config and the history).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::Serialize;
use serde::de::DeserializeOwned;

use super::adam::Adam;
use super::model::Autoencoder;

/// Errors reading or writing weights.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("cannot read or write {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} is not a valid safetensors file")]
    Format {
        path: PathBuf,
        #[source]
        source: safetensors::SafeTensorError,
    },
    #[error("{path}: tensor {name} is missing or has the wrong size for this model")]
    Tensor { path: PathBuf, name: String },
    #[error("{path}: metadata entry {key} is missing or invalid")]
    Metadata { path: PathBuf, key: &'static str },
    #[error("{path} was written with a different training config; remove it to start afresh")]
    ConfigMismatch { path: PathBuf },
}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn bytes_f32(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

/// Every tensor of `model` as (name, dtype, shape, bytes).
fn model_tensors(model: &Autoencoder) -> Vec<(String, Dtype, Vec<usize>, Vec<u8>)> {
    let mut out: Vec<_> = model
        .state_dict()
        .into_iter()
        .map(|(name, shape, values)| (name, Dtype::F32, shape, f32_bytes(values)))
        .collect();
    for (prefix, count) in model.batch_counters() {
        out.push((
            format!("{prefix}.num_batches_tracked"),
            Dtype::I64,
            vec![],
            count.to_le_bytes().to_vec(),
        ));
    }
    out
}

fn write(
    path: &Path,
    tensors: &[(String, Dtype, Vec<usize>, Vec<u8>)],
    metadata: HashMap<String, String>,
) -> Result<(), CheckpointError> {
    let views = tensors.iter().map(|(name, dtype, shape, bytes)| {
        (
            name.clone(),
            TensorView::new(*dtype, shape.clone(), bytes).expect("invariant: sizes match shapes"),
        )
    });
    let bytes = safetensors::serialize(views, Some(metadata)).map_err(|source| {
        CheckpointError::Format {
            path: path.to_path_buf(),
            source,
        }
    })?;
    let tmp = path.with_extension("safetensors.tmp");
    let io = |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    };
    fs_err::write(&tmp, bytes).map_err(io)?;
    fs_err::rename(&tmp, path).map_err(io)
}

/// Writes `model.safetensors`: the state dict, with `metadata` (e.g. the config as JSON) in the header.
pub(crate) fn save_weights<S: std::hash::BuildHasher>(
    path: &Path,
    model: &Autoencoder,
    metadata: &HashMap<String, String, S>,
) -> Result<(), CheckpointError> {
    let metadata = metadata
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    write(path, &model_tensors(model), metadata)
}

fn read(path: &Path) -> Result<Vec<u8>, CheckpointError> {
    fs_err::read(path).map_err(|source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn load_model_tensors(
    path: &Path,
    st: &SafeTensors<'_>,
    model: &mut Autoencoder,
) -> Result<(), CheckpointError> {
    let missing = |name: &str| CheckpointError::Tensor {
        path: path.to_path_buf(),
        name: name.to_string(),
    };
    let names: Vec<String> = model.state_dict().into_iter().map(|(n, _, _)| n).collect();
    for name in names {
        let t = st.tensor(&name).map_err(|_| missing(&name))?;
        if t.dtype() != Dtype::F32 || !model.set_tensor(&name, &bytes_f32(t.data())) {
            return Err(missing(&name));
        }
    }
    for (prefix, _) in model.batch_counters() {
        let name = format!("{prefix}.num_batches_tracked");
        let t = st.tensor(&name).map_err(|_| missing(&name))?;
        let bytes: [u8; 8] = t.data().try_into().map_err(|_| missing(&name))?;
        model.set_batch_counter(&prefix, i64::from_le_bytes(bytes));
    }
    Ok(())
}

const FIT_CONFIG: &str = "fit_config";
const HISTORY: &str = "history";
const ADAM_STEP: &str = "adam_step";

/// What a checkpoint holds besides the config it was written with: the model, the optimiser and the history
/// (any serde value; the trainer's epoch records). `fit` owns the meaning, this module only the bytes.
pub struct State<'a, H> {
    pub model: &'a mut Autoencoder,
    pub adam: &'a mut Adam,
    pub history: &'a mut H,
}

/// Writes a checkpoint: weights, Adam's moments (`adam.m.NNN`, `adam.v.NNN` in parameter order), the config,
/// the history and the optimiser step.
pub fn save<H: Serialize>(
    path: &Path,
    config: &impl Serialize,
    state: State<'_, H>,
) -> Result<(), CheckpointError> {
    let State {
        model,
        adam,
        history,
    } = state;
    let mut tensors = model_tensors(model);
    let shapes: Vec<Vec<usize>> = model.params_mut().iter().map(|p| p.shape.clone()).collect();
    for (i, ((m, v), shape)) in adam.m.iter().zip(&adam.v).zip(shapes).enumerate() {
        let (m, v) = (
            m.as_slice().expect("contiguous"),
            v.as_slice().expect("contiguous"),
        );
        tensors.push((
            format!("adam.m.{i:03}"),
            Dtype::F32,
            shape.clone(),
            f32_bytes(m),
        ));
        tensors.push((format!("adam.v.{i:03}"), Dtype::F32, shape, f32_bytes(v)));
    }
    let metadata = HashMap::from([
        (
            FIT_CONFIG.to_string(),
            serde_json::to_string(config).expect("invariant: config serialises"),
        ),
        (
            HISTORY.to_string(),
            serde_json::to_string(&*history).expect("invariant: history serialises"),
        ),
        (ADAM_STEP.to_string(), adam.step.to_string()),
    ]);
    write(path, &tensors, metadata)
}

/// Restores a checkpoint written by [`save`] with the same config into `state` (built from that config).
pub fn load<H: DeserializeOwned>(
    path: &Path,
    written_with: &impl Serialize,
    state: State<'_, H>,
) -> Result<(), CheckpointError> {
    let State {
        model,
        adam,
        history: history_out,
    } = state;
    let bytes = read(path)?;
    let format = |source| CheckpointError::Format {
        path: path.to_path_buf(),
        source,
    };
    let (_, header) = SafeTensors::read_metadata(&bytes).map_err(format)?;
    let meta = header.metadata().clone().unwrap_or_default();
    let entry = |key: &'static str| {
        meta.get(key).ok_or(CheckpointError::Metadata {
            path: path.to_path_buf(),
            key,
        })
    };
    let bad = |key: &'static str| CheckpointError::Metadata {
        path: path.to_path_buf(),
        key,
    };
    let config: serde_json::Value =
        serde_json::from_str(entry(FIT_CONFIG)?).map_err(|_| bad(FIT_CONFIG))?;
    // Compared after the same text round trip, so that f32 fields compare as they were written.
    let ours: serde_json::Value = serde_json::from_str(
        &serde_json::to_string(written_with).expect("invariant: config serialises"),
    )
    .expect("invariant: our JSON parses");
    if config != ours {
        return Err(CheckpointError::ConfigMismatch {
            path: path.to_path_buf(),
        });
    }
    let history = serde_json::from_str(entry(HISTORY)?).map_err(|_| bad(HISTORY))?;
    let step: u64 = entry(ADAM_STEP)?.parse().map_err(|_| bad(ADAM_STEP))?;
    let st = SafeTensors::deserialize(&bytes).map_err(format)?;
    load_model_tensors(path, &st, model)?;
    let dims: Vec<(usize, usize)> = model.params_mut().iter().map(|p| p.value.dim()).collect();
    let (mut ms, mut vs) = (Vec::new(), Vec::new());
    for (i, dim) in dims.into_iter().enumerate() {
        for (kind, out) in [("m", &mut ms), ("v", &mut vs)] {
            let name = format!("adam.{kind}.{i:03}");
            let t = st.tensor(&name).map_err(|_| CheckpointError::Tensor {
                path: path.to_path_buf(),
                name: name.clone(),
            })?;
            let values =
                ndarray::Array2::from_shape_vec(dim, bytes_f32(t.data())).map_err(|_| {
                    CheckpointError::Tensor {
                        path: path.to_path_buf(),
                        name,
                    }
                })?;
            out.push(values);
        }
    }
    adam.m = ms;
    adam.v = vs;
    adam.step = step;
    *history_out = history;
    Ok(())
}
