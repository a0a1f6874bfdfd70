//! Parameters in training: the ids the optimisers key their moments by, the Polyak average
//! of target networks, and writing safetensors checkpoints. Layouts, flat vectors and
//! reading checkpoints are the acting side's ([`armrl_policy::params`], re-exported here).
//!
//! Every function walks a module's float parameters in burn's visiting order (fields in
//! declaration order; a `Linear` gives weight, then bias), so two modules of one type always
//! agree on the order.

pub use armrl_policy::params::*;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Tensor, TensorData};
use std::collections::BTreeMap;
use std::path::Path;

struct Ids(Vec<burn::module::ParamId>);

impl ModuleVisitor for Ids {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(param.id);
    }
}

/// The ids of `m`'s float parameters, in flattening order (the order of [`layout`]).
pub fn param_ids<M: Module>(m: &M) -> Vec<burn::module::ParamId> {
    let mut ids = Ids(Vec::new());
    m.visit(&mut ids);
    ids.0
}

struct CollectTensors(Vec<Tensor<1>>);

impl ModuleVisitor for CollectTensors {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val().without_autodiff();
        let n = t.shape().num_elements();
        self.0.push(t.reshape([n]));
    }
}

struct Polyak {
    source: std::vec::IntoIter<Tensor<1>>,
    tau: f32,
}

impl ModuleMapper for Polyak {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let source = self
            .source
            .next()
            .expect("source and target share a layout");
        let tau = self.tau;
        // One pass on the host (three tensor operations, each a pass and an allocation,
        // cost twice as much).
        param.map(|target| {
            let (shape, device) = (target.shape(), target.device());
            let source = source.into_data().try_into_vec::<f32>().expect("f32");
            let mut out = target.into_data().try_into_vec::<f32>().expect("f32");
            assert_eq!(out.len(), source.len(), "source and target share a layout");
            for (t, s) in out.iter_mut().zip(&source) {
                *t = *t * (1.0 - tau) + s * tau;
            }
            Tensor::<D>::from_data(TensorData::new(out, shape), &device)
        })
    }
}

/// The Polyak average θ̄ ← τ θ + (1 − τ) θ̄ of a target network toward its source
/// (both on the same device; the target holds no autodiff graph).
pub fn polyak_update<M: Module>(source: &M, target: M, tau: f32) -> M {
    let mut c = CollectTensors(Vec::new());
    source.visit(&mut c);
    target.map(&mut Polyak {
        source: c.0.into_iter(),
        tau,
    })
}

/// Named parameter groups to store in one safetensors file (`<group>.<param name>`).
pub fn named_tensors<M: Module>(
    group: &str,
    m: &M,
    out: &mut BTreeMap<String, (Vec<usize>, Vec<f32>)>,
) {
    for (info, data) in named(m) {
        out.insert(format!("{group}.{}", info.name), (info.shape, data));
    }
}

/// Writes tensors (f32, little-endian) and string metadata as a safetensors file, atomically
/// (temporary file, then rename), so a reader never sees half a checkpoint.
pub fn write_safetensors(
    path: &Path,
    tensors: &BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    metadata: std::collections::HashMap<String, String>,
) -> Result<(), ParamsError> {
    let err = |reason: String| ParamsError::Checkpoint {
        path: path.display().to_string(),
        reason,
    };
    let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = tensors
        .iter()
        .map(|(k, (shape, data))| {
            let b = data.iter().flat_map(|x| x.to_le_bytes()).collect();
            (k.clone(), b, shape.clone())
        })
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = bytes
        .iter()
        .map(|(k, b, shape)| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), b)
                .map(|v| (k.clone(), v))
                .map_err(|e| err(e.to_string()))
        })
        .collect::<Result<_, _>>()?;
    let buf = safetensors::serialize(views, Some(metadata)).map_err(|e| err(e.to_string()))?;
    let tmp = path.with_extension("safetensors.tmp");
    // On the disk before the rename makes it the checkpoint: a crash leaves the old one or
    // the new one, whole. A write that fails (a full disk) leaves no temporary file behind.
    let written = (|| -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        std::io::Write::write_all(&mut f, &buf)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    written.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        err(e.to_string())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::network::{Policy, TwinQ};
    use burn::tensor::Device;

    #[test]
    fn polyak_moves_the_target_by_tau() {
        let device = Device::flex();
        let src = TwinQ::new(2, &[3], 1, &device);
        let tgt = TwinQ::new(2, &[3], 1, &device);
        let (s, t0) = (flatten(&src), flatten(&tgt));
        let t1 = flatten(&polyak_update(&src, tgt, 0.25));
        for ((s, t0), t1) in s.iter().zip(&t0).zip(&t1) {
            assert!((t1 - (0.25 * s + 0.75 * t0)).abs() < 1e-6);
        }
    }

    #[test]
    fn safetensors_round_trip() {
        let device = Device::flex();
        let a = Policy::new(3, &[4], 2, &device);
        let mut tensors = BTreeMap::new();
        named_tensors("actor", &a, &mut tensors);
        let dir = std::env::temp_dir().join(format!("armrl-params-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.safetensors");
        let meta = [("version".to_string(), "3".to_string())]
            .into_iter()
            .collect();
        write_safetensors(&path, &tensors, meta).unwrap();
        let (read, meta) = read_safetensors(&path).unwrap();
        assert_eq!(meta["version"], "3");
        let b = load_group("actor", Policy::new(3, &[4], 2, &device), &read, &path).unwrap();
        assert_eq!(flatten(&a), flatten(&b));
        std::fs::remove_dir_all(dir).unwrap();
    }
}
