//! Parameters as plain data: named layouts, flat f32 vectors (what travels to the actors),
//! and reading safetensors checkpoints (the learner writes them, `armrl_learner::params`).
//!
//! Every function walks a module's float parameters in burn's visiting order (fields in
//! declaration order; a `Linear` gives weight, then bias), so two modules of one type always
//! agree on the order.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Tensor, TensorData};
use std::collections::BTreeMap;
use std::path::Path;

/// Named tensors as a checkpoint holds them: shape and f32 values by name.
pub type Tensors = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// A parameter's name (dotted module path) and shape.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParamInfo {
    /// e.g. `mlp.layers.0.weight`.
    pub name: String,
    /// Dimensions.
    pub shape: Vec<usize>,
}

impl ParamInfo {
    /// Element count.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

/// Errors of loading parameters.
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    /// The flat vector does not fit the network.
    #[error("weights hold {got} values, the network has {expected}")]
    Length {
        /// Values given.
        got: usize,
        /// Values needed.
        expected: usize,
    },
    /// A checkpoint could not be read or written.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// File.
        path: String,
        /// What went wrong.
        reason: String,
    },
}

/// Tracks the module path while visiting.
#[derive(Default)]
struct PathStack(Vec<String>);

impl PathStack {
    fn enter(&mut self, name: &str) {
        self.0.push(name.to_owned());
    }
    fn exit(&mut self) {
        self.0.pop();
    }
    fn name(&self) -> String {
        self.0.join(".")
    }
}

struct Collect {
    path: PathStack,
    out: Vec<(ParamInfo, Vec<f32>)>,
    with_data: bool,
}

impl ModuleVisitor for Collect {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.enter(name);
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.exit();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val();
        let shape = t.dims().to_vec();
        let data = if self.with_data {
            t.into_data().try_into_vec::<f32>().expect("f32 parameters")
        } else {
            Vec::new()
        };
        self.out.push((
            ParamInfo {
                name: self.path.name(),
                shape,
            },
            data,
        ));
    }
}

fn collect<M: Module>(m: &M, with_data: bool) -> Vec<(ParamInfo, Vec<f32>)> {
    let mut c = Collect {
        path: PathStack::default(),
        out: Vec::new(),
        with_data,
    };
    m.visit(&mut c);
    c.out
}

/// Names and shapes of `m`'s float parameters, in flattening order.
pub fn layout<M: Module>(m: &M) -> Vec<ParamInfo> {
    collect(m, false).into_iter().map(|(i, _)| i).collect()
}

/// FNV-1a over names and shapes: equal for equal layouts, different (in practice) otherwise.
pub fn layout_hash(layout: &[ParamInfo]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for b in bytes {
            h ^= u64::from(*b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for p in layout {
        eat(p.name.as_bytes());
        for d in &p.shape {
            eat(&(*d as u64).to_le_bytes());
        }
        eat(b";");
    }
    h
}

/// All float parameters of `m`, concatenated.
pub fn flatten<M: Module>(m: &M) -> Vec<f32> {
    collect(m, true).into_iter().flat_map(|(_, d)| d).collect()
}

struct LoadFlat<'a> {
    data: &'a [f32],
    offset: usize,
}

impl ModuleMapper for LoadFlat<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let data = self.data;
        let offset = &mut self.offset;
        param.map(|old| {
            let shape = old.shape();
            let n = shape.num_elements();
            let device = old.device();
            let require_grad = old.is_require_grad();
            let end = (*offset + n).min(data.len());
            let mut values = data[(*offset).min(end)..end].to_vec();
            values.resize(n, 0.0);
            *offset += n;
            let new = Tensor::<D>::from_data(TensorData::new(values, shape), &device);
            if require_grad {
                new.require_grad()
            } else {
                new
            }
        })
    }
}

/// `m` with its parameters replaced by `flat` (in [`flatten`] order).
pub fn load_flat<M: Module>(m: M, flat: &[f32]) -> Result<M, ParamsError> {
    let expected = m.num_params();
    if flat.len() != expected {
        return Err(ParamsError::Length {
            got: flat.len(),
            expected,
        });
    }
    let mut loader = LoadFlat {
        data: flat,
        offset: 0,
    };
    Ok(m.map(&mut loader))
}

/// Every float parameter of `m` with its name and shape, in flattening order.
pub fn named<M: Module>(m: &M) -> Vec<(ParamInfo, Vec<f32>)> {
    collect(m, true)
}

/// Reads every f32 tensor of a safetensors file, with its metadata.
#[allow(clippy::type_complexity)]
pub fn read_safetensors(
    path: &Path,
) -> Result<(Tensors, std::collections::HashMap<String, String>), ParamsError> {
    let err = |reason: String| ParamsError::Checkpoint {
        path: path.display().to_string(),
        reason,
    };
    let buf = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    let (_, meta) =
        safetensors::SafeTensors::read_metadata(&buf).map_err(|e| err(e.to_string()))?;
    let st = safetensors::SafeTensors::deserialize(&buf).map_err(|e| err(e.to_string()))?;
    let mut out = BTreeMap::new();
    for (name, view) in st.tensors() {
        if view.dtype() != safetensors::Dtype::F32 {
            return Err(err(format!(
                "tensor {name} is {:?}, expected F32",
                view.dtype()
            )));
        }
        let data = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        out.insert(name, (view.shape().to_vec(), data));
    }
    Ok((out, meta.metadata().clone().unwrap_or_default()))
}

/// Rebuilds a group of parameters of `m` from tensors named `<group>.<param name>`.
pub fn load_group<M: Module>(
    group: &str,
    m: M,
    tensors: &Tensors,
    path: &Path,
) -> Result<M, ParamsError> {
    let mut flat = Vec::with_capacity(m.num_params());
    for info in layout(&m) {
        let key = format!("{group}.{}", info.name);
        let Some((shape, data)) = tensors.get(&key) else {
            return Err(ParamsError::Checkpoint {
                path: path.display().to_string(),
                reason: format!("tensor {key} is missing"),
            });
        };
        if *shape != info.shape {
            return Err(ParamsError::Checkpoint {
                path: path.display().to_string(),
                reason: format!(
                    "tensor {key} has shape {shape:?}, the network needs {:?}",
                    info.shape
                ),
            });
        }
        flat.extend_from_slice(data);
    }
    load_flat(m, &flat)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::network::Policy;
    use burn::tensor::Device;

    #[test]
    fn flatten_then_load_is_the_identity_and_the_layout_is_named() {
        let device = Device::flex();
        let a = Policy::new(3, &[4], 2, &device);
        let b = Policy::new(3, &[4], 2, &device);
        let flat = flatten(&a);
        assert_eq!(flat.len(), a.num_params());
        assert_ne!(flat, flatten(&b));
        let b = load_flat(b, &flat).unwrap();
        assert_eq!(flatten(&b), flat);
        let names: Vec<String> = layout(&a).into_iter().map(|p| p.name).collect();
        assert_eq!(
            names,
            [
                "mlp.layers.0.weight",
                "mlp.layers.0.bias",
                "mlp.layers.1.weight",
                "mlp.layers.1.bias"
            ]
        );
        assert!(matches!(
            load_flat(a, &flat[1..]),
            Err(ParamsError::Length { .. })
        ));
    }

    #[test]
    fn layout_hash_tells_shapes_apart() {
        let device = Device::flex();
        let a = layout_hash(&layout(&Policy::new(3, &[4], 2, &device)));
        let b = layout_hash(&layout(&Policy::new(3, &[5], 2, &device)));
        let c = layout_hash(&layout(&Policy::new(3, &[4], 2, &device)));
        assert_ne!(a, b);
        assert_eq!(a, c);
    }
}
