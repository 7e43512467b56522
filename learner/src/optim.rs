//! Adam over a `VarMap`, with its moments saved beside the weights, and a seeded
//! initialisation: candle's CPU initialisers draw from the thread RNG, and a resumed
//! run must continue exactly where it stopped.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Result, Tensor, Var};
use candle_nn::VarMap;

/// SplitMix64: the learner's seeded random source (init, shuffling).
#[derive(Clone, Debug)]
pub struct SplitMix(pub u64);

impl SplitMix {
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// A Fisher-Yates shuffle of `items`.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = (self.next_u64() % (i as u64 + 1)) as usize;
            items.swap(i, j);
        }
    }
}

/// The variables by name, sorted (a fixed order for init and updates).
pub fn sorted_vars(vars: &VarMap) -> Vec<(String, Var)> {
    let map = vars.data().lock().unwrap_or_else(|e| e.into_inner());
    let mut all: Vec<(String, Var)> = map.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    all.sort_by(|a, b| a.0.cmp(&b.0));
    all
}

/// Re-initialises every variable from `seed`: weights uniform in +-1/sqrt(fan_in)
/// (PyTorch's default for linear and conv layers), biases zero.
pub fn seeded_init(vars: &VarMap, seed: u64, device: &Device) -> Result<()> {
    let mut rng = SplitMix(seed);
    for (name, var) in sorted_vars(vars) {
        let dims = var.dims().to_vec();
        let n: usize = dims.iter().product();
        let values: Vec<f32> = if name.ends_with("bias") {
            vec![0.0; n]
        } else {
            let fan_in: usize = dims.iter().skip(1).product::<usize>().max(1);
            let bound = 1.0 / (fan_in as f64).sqrt();
            (0..n).map(|_| ((2.0 * rng.unit() - 1.0) * bound) as f32).collect()
        };
        var.set(&Tensor::from_vec(values, dims, device)?)?;
    }
    Ok(())
}

/// Adam (Kingma & Ba) with bias correction; no weight decay.
pub struct Adam {
    vars: Vec<(String, Var)>,
    first: Vec<Tensor>,
    second: Vec<Tensor>,
    /// Updates taken so far.
    pub steps: u64,
    /// Learning rate.
    pub lr: f64,
}

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

impl Adam {
    /// Fresh moments for every variable of `vars`.
    pub fn new(vars: &VarMap, lr: f64) -> Result<Adam> {
        let vars = sorted_vars(vars);
        let first = vars.iter().map(|(_, v)| v.zeros_like()).collect::<Result<Vec<_>>>()?;
        let second = first.clone();
        Ok(Adam { vars, first, second, steps: 0, lr })
    }

    /// One update from the gradients of `loss`.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        let grads = loss.backward()?;
        self.steps += 1;
        let t = self.steps as i32;
        let (c1, c2) = (1.0 - BETA1.powi(t), 1.0 - BETA2.powi(t));
        for (i, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else { continue };
            let m = ((&self.first[i] * BETA1)? + (g * (1.0 - BETA1))?)?;
            let v = ((&self.second[i] * BETA2)? + (g.sqr()? * (1.0 - BETA2))?)?;
            let update = ((&m / c1)? / ((&v / c2)?.sqrt()? + EPS)?)?;
            var.set(&(var.as_tensor() - (update * self.lr)?)?)?;
            self.first[i] = m;
            self.second[i] = v;
        }
        Ok(())
    }

    /// Writes the moments and the step count (safetensors).
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut out: HashMap<String, Tensor> = HashMap::new();
        for (i, (name, _)) in self.vars.iter().enumerate() {
            out.insert(format!("m.{name}"), self.first[i].clone());
            out.insert(format!("v.{name}"), self.second[i].clone());
        }
        let steps = Tensor::new(&[self.steps as f64], &Device::Cpu)?;
        out.insert("steps".into(), steps);
        candle_core::safetensors::save(&out, path)
    }

    /// Reads what [`Adam::save`] wrote; every variable must have its moments.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let saved = candle_core::safetensors::load(path, &Device::Cpu)?;
        for (i, (name, var)) in self.vars.iter().enumerate() {
            for (key, slot) in [(format!("m.{name}"), &mut self.first[i]), (format!("v.{name}"), &mut self.second[i])] {
                let t = saved.get(&key).ok_or_else(|| candle_core::Error::Msg(format!("no `{key}`")))?;
                if t.dims() != var.dims() {
                    return Err(candle_core::Error::Msg(format!("`{key}` has shape {:?}", t.dims())));
                }
                *slot = t.clone();
            }
        }
        let steps = saved.get("steps").ok_or_else(|| candle_core::Error::Msg("no `steps`".into()))?;
        self.steps = steps.to_vec1::<f64>()?.first().copied().unwrap_or(0.0) as u64;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_minimises_a_quadratic() -> Result<()> {
        let vars = VarMap::new();
        let x = vars.get(2, "x", candle_nn::Init::Const(3.0), candle_core::DType::F32, &Device::Cpu)?;
        let mut adam = Adam::new(&vars, 0.1)?;
        for _ in 0..300 {
            let loss = (&x - 1.0)?.sqr()?.sum_all()?;
            adam.backward_step(&loss)?;
        }
        let v = x.to_vec1::<f32>()?;
        assert!(v.iter().all(|x| (x - 1.0).abs() < 1e-2), "{v:?}");
        Ok(())
    }

    #[test]
    fn seeded_init_is_reproducible_and_seed_dependent() -> Result<()> {
        let make = |seed| -> Result<Vec<f32>> {
            let vars = VarMap::new();
            let w = vars.get((4, 8), "w.weight", candle_nn::Init::Const(0.0), candle_core::DType::F32, &Device::Cpu)?;
            seeded_init(&vars, seed, &Device::Cpu)?;
            w.flatten_all()?.to_vec1::<f32>()
        };
        assert_eq!(make(1)?, make(1)?);
        assert_ne!(make(1)?, make(2)?);
        assert!(make(1)?.iter().all(|v| v.abs() <= 1.0 / 8f32.sqrt()));
        Ok(())
    }
}
