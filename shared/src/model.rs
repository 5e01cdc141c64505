//! The model file of SPEC §7: safetensors with f64 tensors `centers` [N,10], `weights` [N,3],
//! `bias` [3], `gamma` [1], `input_mean` [10], `input_scale` [10], `output_mean` [3],
//! `output_scale` [3]; metadata `format` = "reach-rbf", `format_version` and the training settings.
//!
//! Version 1 is SPEC §7 as written: the network reads x of SPEC §3 (world frame). Version 2 adds
//! the metadata key `input_frame` (`"world"` or `"arm"`, [`InputFrame`]): an `"arm"` network turns
//! the tip error by −q1 and drops q1 before normalising. A world-frame model is still written as
//! version 1 (the same bytes as before version 2 existed), so a reader of version 1 only refuses
//! exactly the files it would misread. Version 3 adds `yaw_scale` (`"power,floor,reference"`,
//! [`YawScale`]: the network's first output is τ1 over the nominal arm's yaw-inertia factor) on
//! top of version 2's `input_frame`; a model without one is written as before, so readers of
//! versions 1 and 2 refuse only the files whose τ1 they would misread.
//!
//! Loading checks everything a corrupt or foreign file can get wrong and names the problem.

use std::collections::HashMap;
use std::path::Path;

use safetensors::SafeTensors;
use safetensors::tensor::{Dtype, TensorView};

use crate::rbf::{DIM, InputFrame, OUT, RbfNetwork, RbfParams, YawScale};

pub const FORMAT: &str = "reach-rbf";
/// The version written for a world-frame model (SPEC §7 as written).
pub const FORMAT_VERSION: &str = "1";
/// The version written for a model with another [`InputFrame`] (metadata `input_frame`).
pub const FORMAT_VERSION_FRAME: &str = "2";
/// The version written for a model with a [`YawScale`] (metadata `yaw_scale` and `input_frame`).
pub const FORMAT_VERSION_YAW: &str = "3";

/// `yaw_scale`'s metadata text: "power,floor,reference".
pub fn yaw_scale_text(s: &YawScale) -> String {
    format!("{},{},{}", s.power, s.floor, s.reference)
}

/// Parses `yaw_scale`'s metadata text, or says what is wrong with it.
pub fn parse_yaw_scale(t: &str) -> Result<YawScale, String> {
    let v: Result<Vec<f64>, _> = t.split(',').map(|x| x.trim().parse::<f64>()).collect();
    let Ok(Ok([power, floor, reference])) = v.map(<[f64; 3]>::try_from) else {
        return Err(format!(
            "{t:?} is not three numbers \"power,floor,reference\""
        ));
    };
    let s = YawScale {
        power,
        floor,
        reference,
    };
    s.check().map_err(|p| format!("{t:?}: {p}"))?;
    Ok(s)
}

/// A model file that could not be used, with what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("cannot read model {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("model is not a valid safetensors file (truncated or corrupt?): {0}")]
    Corrupt(String),
    #[error("model tensor `{0}` is missing")]
    Missing(&'static str),
    #[error("model tensor `{name}` has dtype {dtype}, expected F64")]
    Dtype { name: &'static str, dtype: String },
    #[error("model tensor `{name}` has shape {shape:?}, expected {expected}")]
    Shape {
        name: &'static str,
        shape: Vec<usize>,
        expected: String,
    },
    #[error("model tensor `{name}` holds a NaN or Inf at element {index}")]
    NotFinite { name: &'static str, index: usize },
    #[error("model `{field}` is invalid: {problem}")]
    Invalid {
        field: &'static str,
        problem: String,
    },
    #[error(
        "model format version {found:?} is not supported (this build reads versions {FORMAT_VERSION}, {FORMAT_VERSION_FRAME} and {FORMAT_VERSION_YAW} of `{FORMAT}`)"
    )]
    Version { found: String },
    #[error("cannot write model {path}: {source}")]
    Write {
        path: String,
        source: std::io::Error,
    },
}

/// A loaded model: the parameters and the metadata the file carried.
#[derive(Debug, Clone)]
pub struct Model {
    pub params: RbfParams,
    pub metadata: HashMap<String, String>,
}

fn tensor<'a>(st: &'a SafeTensors<'a>, name: &'static str) -> Result<TensorView<'a>, ModelError> {
    let t = st.tensor(name).map_err(|_| ModelError::Missing(name))?;
    if t.dtype() != Dtype::F64 {
        return Err(ModelError::Dtype {
            name,
            dtype: format!("{:?}", t.dtype()),
        });
    }
    Ok(t)
}

fn values(t: &TensorView<'_>, name: &'static str) -> Result<Vec<f64>, ModelError> {
    let v: Vec<f64> = t
        .data()
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().expect("chunks of 8")))
        .collect();
    if let Some(index) = v.iter().position(|x| !x.is_finite()) {
        return Err(ModelError::NotFinite { name, index });
    }
    Ok(v)
}

fn fixed<const K: usize>(st: &SafeTensors<'_>, name: &'static str) -> Result<[f64; K], ModelError> {
    let t = tensor(st, name)?;
    if t.shape() != [K] {
        return Err(ModelError::Shape {
            name,
            shape: t.shape().to_vec(),
            expected: format!("[{K}]"),
        });
    }
    let v = values(&t, name)?;
    Ok(v.try_into().expect("shape checked"))
}

impl Model {
    /// Parses a model from bytes.
    pub fn from_bytes(bytes: &[u8]) -> Result<Model, ModelError> {
        let (_, meta) =
            SafeTensors::read_metadata(bytes).map_err(|e| ModelError::Corrupt(e.to_string()))?;
        let metadata: HashMap<String, String> = meta.metadata().clone().unwrap_or_default();
        let invalid_frame = |problem: String| ModelError::Invalid {
            field: "input_frame",
            problem,
        };
        let version = metadata.get("format_version").map(String::as_str);
        let frame = match (version, metadata.get("input_frame").map(String::as_str)) {
            (Some(FORMAT_VERSION), None | Some("world")) => InputFrame::World,
            (Some(FORMAT_VERSION), Some(f)) => {
                return Err(invalid_frame(format!(
                    "{f:?} in a version {FORMAT_VERSION} file (version {FORMAT_VERSION} is world-frame only)"
                )));
            }
            (Some(FORMAT_VERSION_FRAME | FORMAT_VERSION_YAW), None) => {
                return Err(invalid_frame(format!(
                    "missing (version {} files name their input frame)",
                    version.unwrap_or_default()
                )));
            }
            (Some(FORMAT_VERSION_FRAME | FORMAT_VERSION_YAW), Some(f)) => InputFrame::from_name(f)
                .ok_or_else(|| invalid_frame(format!("{f:?} is not \"world\" or \"arm\"")))?,
            (Some(v), _) => return Err(ModelError::Version { found: v.into() }),
            (None, _) => {
                return Err(ModelError::Version {
                    found: "(none: metadata has no format_version)".into(),
                });
            }
        };
        let invalid_yaw = |problem: String| ModelError::Invalid {
            field: "yaw_scale",
            problem,
        };
        let yaw_scale = match (version, metadata.get("yaw_scale")) {
            (Some(FORMAT_VERSION_YAW), Some(t)) => Some(parse_yaw_scale(t).map_err(invalid_yaw)?),
            (Some(FORMAT_VERSION_YAW), None) => {
                return Err(invalid_yaw(format!(
                    "missing (version {FORMAT_VERSION_YAW} files carry their yaw scale)"
                )));
            }
            (_, Some(t)) => {
                return Err(invalid_yaw(format!(
                    "{t:?} in a version {} file (only version {FORMAT_VERSION_YAW} has one)",
                    version.unwrap_or_default()
                )));
            }
            (_, None) => None,
        };
        let st = SafeTensors::deserialize(bytes).map_err(|e| ModelError::Corrupt(e.to_string()))?;
        let c = tensor(&st, "centers")?;
        let n = match c.shape() {
            [n, DIM] if *n > 0 => *n,
            s => {
                return Err(ModelError::Shape {
                    name: "centers",
                    shape: s.to_vec(),
                    expected: "[N, 10] with N >= 1".into(),
                });
            }
        };
        let centers = values(&c, "centers")?;
        let w = tensor(&st, "weights")?;
        if w.shape() != [n, OUT] {
            return Err(ModelError::Shape {
                name: "weights",
                shape: w.shape().to_vec(),
                expected: format!("[{n}, 3] (N from centers)"),
            });
        }
        let weights = values(&w, "weights")?;
        let bias = fixed::<OUT>(&st, "bias")?;
        let [gamma] = fixed::<1>(&st, "gamma")?;
        if gamma <= 0.0 {
            return Err(ModelError::Invalid {
                field: "gamma",
                problem: format!("{gamma} is not positive"),
            });
        }
        let input_mean = fixed::<DIM>(&st, "input_mean")?;
        let input_scale = fixed::<DIM>(&st, "input_scale")?;
        let output_mean = fixed::<OUT>(&st, "output_mean")?;
        let output_scale = fixed::<OUT>(&st, "output_scale")?;
        if let Some(i) = input_scale.iter().position(|s| *s <= 0.0) {
            return Err(ModelError::Invalid {
                field: "input_scale",
                problem: format!("element {i} is {} (must be > 0)", input_scale[i]),
            });
        }
        if let Some(i) = output_scale.iter().position(|s| *s <= 0.0) {
            return Err(ModelError::Invalid {
                field: "output_scale",
                problem: format!("element {i} is {} (must be > 0)", output_scale[i]),
            });
        }
        Ok(Model {
            params: RbfParams {
                centers,
                weights,
                bias,
                gamma,
                input_mean,
                input_scale,
                output_mean,
                output_scale,
                frame,
                yaw_scale,
            },
            metadata,
        })
    }

    /// Reads a model file.
    pub fn load(path: &Path) -> Result<Model, ModelError> {
        let bytes = std::fs::read(path).map_err(|source| ModelError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Model::from_bytes(&bytes)
    }

    /// The network, ready for inference.
    pub fn network(&self) -> RbfNetwork {
        RbfNetwork::new(&self.params)
    }

    /// Serialises to safetensors bytes. `metadata` gains `format` and `format_version`.
    ///
    /// Written here rather than with `safetensors::serialize`, which emits the metadata map in
    /// `HashMap` order (random per process): this writer sorts the metadata keys and lays the
    /// tensors out in a fixed order, so the same model gives the same bytes every time (the
    /// shipped model is rebuilt bit for bit). The result is read back by the safetensors crate.
    pub fn to_bytes(&self) -> Vec<u8> {
        let p = &self.params;
        let tensors: [(&str, Vec<usize>, &[f64]); 8] = [
            ("centers", vec![p.centers.len() / DIM, DIM], &p.centers),
            ("weights", vec![p.weights.len() / OUT, OUT], &p.weights),
            ("bias", vec![OUT], &p.bias),
            ("gamma", vec![1], std::slice::from_ref(&p.gamma)),
            ("input_mean", vec![DIM], &p.input_mean),
            ("input_scale", vec![DIM], &p.input_scale),
            ("output_mean", vec![OUT], &p.output_mean),
            ("output_scale", vec![OUT], &p.output_scale),
        ];
        let mut meta: std::collections::BTreeMap<String, String> = self
            .metadata
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        meta.insert("format".into(), FORMAT.into());
        meta.remove("yaw_scale");
        match (p.frame, p.yaw_scale) {
            (InputFrame::World, None) => {
                meta.remove("input_frame");
                meta.insert("format_version".into(), FORMAT_VERSION.into());
            }
            (f, None) => {
                meta.insert("input_frame".into(), f.name().into());
                meta.insert("format_version".into(), FORMAT_VERSION_FRAME.into());
            }
            (f, Some(s)) => {
                meta.insert("input_frame".into(), f.name().into());
                meta.insert("yaw_scale".into(), yaw_scale_text(&s));
                meta.insert("format_version".into(), FORMAT_VERSION_YAW.into());
            }
        }
        let mut header = serde_json::Map::new();
        header.insert(
            "__metadata__".into(),
            serde_json::to_value(&meta).expect("strings"),
        );
        let mut offset = 0usize;
        for (name, shape, data) in &tensors {
            let len = data.len() * 8;
            header.insert(
                (*name).into(),
                serde_json::json!({
                    "dtype": "F64",
                    "shape": shape,
                    "data_offsets": [offset, offset + len],
                }),
            );
            offset += len;
        }
        // serde_json's Map keeps insertion order only with `preserve_order`; without it, it is a
        // BTreeMap (sorted keys): either way the order is fixed.
        let mut head = serde_json::to_vec(&header).expect("plain data");
        while !head.len().is_multiple_of(8) {
            head.push(b' ');
        }
        let mut out = Vec::with_capacity(8 + head.len() + offset);
        out.extend_from_slice(&(head.len() as u64).to_le_bytes());
        out.extend_from_slice(&head);
        for (_, _, data) in &tensors {
            for x in data.iter() {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
        out
    }

    /// Writes the model atomically (temporary file, then rename): a failed write leaves any
    /// existing file untouched.
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        let tmp = path.with_extension("safetensors.tmp");
        let err = |source| ModelError::Write {
            path: path.display().to_string(),
            source,
        };
        std::fs::write(&tmp, self.to_bytes()).map_err(err)?;
        std::fs::rename(&tmp, path).map_err(err)
    }
}
