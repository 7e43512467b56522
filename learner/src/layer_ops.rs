//! The network's layers as custom candle ops that skip work candle's autodiff does
//! and nothing reads. Each gives the values and gradients candle's own `Linear` and
//! relu give, bit for bit: it reuses candle's products and adds in candle's order
//! (tested here).
//!
//! - [`data_matmul_t`]: `x · wᵀ` for a data matrix `x` (the encoder's first layer, whose
//!   input is the batch's unfolded images). candle's matmul backward computes the
//!   gradient of both operands whatever they are, so every batch it made a product as
//!   large as the forward one ([B * cells, 64] x [64, 576]), a zeroed [B * cells, 576]
//!   buffer (21 MB at a batch of 64) and an add into it, for the images' gradient.
//! - [`add_bias`]: `x + b` over rows. candle sums a broadcast's gradient back with two
//!   integer divisions per element (its general reduction), which for the encoder's
//!   [B * cells, 64] biases cost a tenth of a training step; here it is a plain loop
//!   that adds the rows in the same order.
//! - [`relu`]: candle's relu backward makes a zero tensor, compares against it, converts
//!   the mask to f32 and multiplies: four passes over [B * cells, 64] where one does.
//!
//! What they saved per epoch is in docs/results/learner.md.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Device, Layout, Result, Shape, Storage, Tensor};

/// `x · wᵀ` ([rows, in] x [out, in]ᵀ = [rows, out]) with a gradient for `w` only.
pub fn data_matmul_t(x: &Tensor, w: &Tensor) -> Result<Tensor> {
    w.apply_op1(DataMatmulT { x: x.clone() })
}

/// `x + b` for `x` [rows, n] and `b` [n], with both gradients.
pub fn add_bias(x: &Tensor, b: &Tensor) -> Result<Tensor> {
    x.apply_op2(b, AddBias)
}

/// `max(x, 0)`, whose gradient passes where `x >= 0` (as candle's).
pub fn relu(x: &Tensor) -> Result<Tensor> {
    x.apply_op1(Relu)
}

/// A contiguous f32 slice of a CPU storage, or an error naming `what`.
fn f32_slice<'a>(storage: &'a CpuStorage, layout: &Layout, what: &str) -> Result<&'a [f32]> {
    match layout.contiguous_offsets() {
        Some((a, b)) => Ok(&storage.as_slice::<f32>()?[a..b]),
        None => Err(candle_core::Error::Msg(format!("{what} must be contiguous"))),
    }
}

/// Runs `f` on a tensor's values as one contiguous f32 slice (copied only if strided).
fn with_values<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let t = t.contiguous()?;
    let (stored, layout) = t.storage_and_layout();
    match &*stored {
        Storage::Cpu(cpu) => Ok(f(f32_slice(cpu, layout, "a tensor")?)),
        _ => Err(candle_core::Error::Msg("the built-in policy runs on the CPU only".into())),
    }
}

struct DataMatmulT {
    x: Tensor,
}

impl CustomOp1 for DataMatmulT {
    fn name(&self) -> &'static str {
        "data-matmul-t"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let w =
            Tensor::from_slice(f32_slice(storage, layout, "data_matmul_t's weight")?, layout.shape(), &Device::Cpu)?;
        // candle's own product, as `Linear` computes it.
        let y = self.x.matmul(&w.t()?)?;
        let values = with_values(&y, <[f32]>::to_vec)?;
        Ok((CpuStorage::F32(values), y.shape().clone()))
    }

    fn bwd(&self, _w: &Tensor, _y: &Tensor, grad_y: &Tensor) -> Result<Option<Tensor>> {
        // What candle's matmul and transpose backward give `w` for `x.matmul(&w.t())`.
        Ok(Some(self.x.t()?.matmul(grad_y)?.t()?))
    }
}

struct Relu;

impl CustomOp1 for Relu {
    fn name(&self) -> &'static str {
        "relu"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(storage, layout, "relu's input")?;
        Ok((CpuStorage::F32(x.iter().map(|v| v.max(0.0)).collect()), layout.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, _y: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        // candle's: grad * (x >= 0) as f32, so a negative gradient where x < 0 is -0.
        let passed = with_values(x, |x| {
            with_values(grad, |g| {
                g.iter().zip(x).map(|(g, x)| g * if *x >= 0.0 { 1.0 } else { 0.0 }).collect::<Vec<f32>>()
            })
        })??;
        Ok(Some(Tensor::from_vec(passed, x.shape(), &Device::Cpu)?))
    }
}

struct AddBias;

impl CustomOp2 for AddBias {
    fn name(&self) -> &'static str {
        "add-bias"
    }

    fn cpu_fwd(&self, xs: &CpuStorage, xl: &Layout, bs: &CpuStorage, bl: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, b) = (f32_slice(xs, xl, "add_bias's input")?, f32_slice(bs, bl, "add_bias's bias")?);
        let &[_, n] = xl.dims() else {
            return Err(candle_core::Error::Msg(format!("add_bias: input {:?} is not [rows, n]", xl.dims())));
        };
        if bl.dims() != [n] {
            return Err(candle_core::Error::Msg(format!("add_bias: bias {:?} for rows of {n}", bl.dims())));
        }
        let mut out = Vec::with_capacity(x.len());
        for row in x.chunks_exact(n) {
            out.extend(row.iter().zip(b).map(|(v, c)| v + c));
        }
        Ok((CpuStorage::F32(out), xl.shape().clone()))
    }

    fn bwd(&self, _x: &Tensor, b: &Tensor, _y: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let n = b.elem_count();
        // Rows added in order from zero, as candle's reduction adds them.
        let sums = with_values(grad, |g| {
            let mut sums = vec![0f32; n];
            for row in g.chunks_exact(n) {
                for (s, v) in sums.iter_mut().zip(row) {
                    *s += v;
                }
            }
            sums
        })?;
        Ok((Some(grad.clone()), Some(Tensor::from_vec(sums, n, &Device::Cpu)?)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Module, Var};

    fn bits(t: &Tensor) -> Vec<u32> {
        t.flatten_all().and_then(|t| t.to_vec1::<f32>()).unwrap_or_default().iter().map(|v| v.to_bits()).collect()
    }

    /// Values the layer never sees exactly (fractions of 1/7), signs mixed.
    fn filled(rows: usize, cols: usize, seed: usize) -> Result<Tensor> {
        let v: Vec<f32> =
            (0..rows * cols).map(|i| (((i * 7919 + seed * 104_729) % 201) as f32 - 100.0) / 7.0).collect();
        Tensor::from_vec(v, (rows, cols), &Device::Cpu)
    }

    #[test]
    fn values_and_gradients_are_candles_linear_bit_for_bit() -> Result<()> {
        // A data input through both layers, then a relu and a loss, as in the encoder.
        let x = filled(300, 40, 1)?;
        let w1 = Var::from_tensor(&filled(24, 40, 2)?)?;
        let b1 = Var::from_tensor(&filled(1, 24, 3)?.flatten_all()?)?;
        let w2 = Var::from_tensor(&filled(8, 24, 4)?)?;
        let b2 = Var::from_tensor(&filled(1, 8, 5)?.flatten_all()?)?;
        let ours = {
            let h = relu(&add_bias(&data_matmul_t(&x, w1.as_tensor())?, b1.as_tensor())?)?;
            add_bias(&h.matmul(&w2.as_tensor().t()?)?, b2.as_tensor())?
        };
        let theirs = {
            let l1 = candle_nn::Linear::new(w1.as_tensor().clone(), Some(b1.as_tensor().clone()));
            let l2 = candle_nn::Linear::new(w2.as_tensor().clone(), Some(b2.as_tensor().clone()));
            l2.forward(&l1.forward(&x)?.relu()?)?
        };
        assert_eq!(bits(&ours), bits(&theirs));
        let (g_ours, g_theirs) = (ours.abs()?.mean_all()?.backward()?, theirs.abs()?.mean_all()?.backward()?);
        for v in [&w1, &b1, &w2, &b2] {
            let (a, b) = (g_ours.get(v.as_tensor()), g_theirs.get(v.as_tensor()));
            let (Some(a), Some(b)) = (a, b) else { panic!("a variable has no gradient") };
            assert_eq!(a.dims(), b.dims());
            assert_eq!(bits(a), bits(b));
            assert!(bits(a).iter().any(|&v| v != 0), "a gradient that is all zero proves nothing");
        }
        // The data input gets no gradient from ours.
        assert!(g_ours.get(&x).is_none());
        assert_eq!(ours.dtype(), DType::F32);
        Ok(())
    }

    #[test]
    fn mismatched_shapes_are_errors() -> Result<()> {
        let x = filled(4, 3, 1)?;
        assert!(add_bias(&x, &Tensor::zeros(4, DType::F32, &Device::Cpu)?).is_err());
        assert!(add_bias(&x.flatten_all()?, &Tensor::zeros(3, DType::F32, &Device::Cpu)?).is_err());
        assert!(data_matmul_t(&x, &filled(2, 5, 2)?).is_err());
        Ok(())
    }
}
