//! `linear` (torch.nn.functional.linear: y = x·Wᵀ + b) with backward, on the NT-dot kernel
//! where the shapes allow it and the tiled GEMM otherwise.

use super::nchw;
use crate::autograd::{record, Backward, GradSink};
use crate::error::{Error, Result};
use crate::ops::matmul::{dims2, product, Bias, Gemm, GemmKernel};
use crate::ops::reduce;
use crate::tensor::{expect_shape, Tensor};

struct LinearBackward {
    has_bias: bool,
}
impl Backward for LinearBackward {
    fn name(&self) -> &'static str {
        "linear"
    }
    fn backward(&self, inputs: &[Tensor], g: &Tensor, grads: &mut GradSink) -> Result<()> {
        let (x, w) = (&inputs[0], &inputs[1]);
        let (batch, fin) = (x.dims()[0], x.dims()[1]);
        let fout = w.dims()[0];
        // dx [B, in] = g [B, out] · W [out, in]
        grads.accumulate_with(x, |into| product(g, w, Gemm::new(batch, fin, fout, false, false), into))?;
        // dW [out, in] = gᵀ · x  (g stored [B, out] = [K', M']: trans_a)
        grads.accumulate_with(w, |into| product(g, x, Gemm::new(fout, fin, batch, true, false), into))?;
        if self.has_bias {
            let b = &inputs[2];
            grads.accumulate_with(b, |into| reduce::sum_axis_into(g, 1, batch, fout, 1.0, into))?;
        }
        Ok(())
    }
}

/// `y = x·Wᵀ + b` with x [B, in], W [out, in] (PyTorch's layout) and b \[out\].
pub fn linear(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> Result<Tensor> {
    x.check_same_gpu(w, "linear")?;
    let (batch, fin) = dims2("linear", "input", x)?;
    let (fout, win) = dims2("linear", "weight", w)?;
    if fin != win {
        return Err(Error::shape(
            "linear",
            format!("input {} has {fin} features but weight {} expects {win}", x.shape(), w.shape()),
        ));
    }
    if let Some(b) = b {
        expect_shape("linear", "bias", b, &[fout])?;
    }
    let out = Tensor::uninit(x.gpu(), [batch, fout])?;
    linear_forward(x, w, b, &out, (batch, fin, fout))?;
    let mut inputs = vec![x, w];
    if let Some(b) = b {
        inputs.push(b);
    }
    Ok(record(out, &inputs, || Box::new(LinearBackward { has_bias: b.is_some() })))
}

/// out = x·Wᵀ (+ b): the NT-dot kernel in one chunk where batch, in and out are multiples of
/// 4 (vec4 loads along K from both operands, 4×4 outputs per thread: a squeeze-excite's
/// [16, 672]·[168, 672]ᵀ is 168 threads where the scalar tiled kernel ran 3 of its 64×64
/// tiles), else the tiled GEMM with B transposed.
fn linear_forward(x: &Tensor, w: &Tensor, b: Option<&Tensor>, out: &Tensor, dims: (usize, usize, usize)) -> Result<()> {
    let (batch, fin, fout) = dims;
    let aligned = |t: &Tensor| t.buffer().1.is_multiple_of(16);
    if [batch, fin, fout].iter().all(|&d| d > 0 && d % 4 == 0) && [x, w, out].into_iter().chain(b).all(aligned) {
        nchw::NtDot::single(batch, fout, fin).run(x, w, b, out, GemmKernel::Tiled)?;
        return Ok(());
    }
    let bias = b.map_or(Bias::None, Bias::PerColumn);
    Gemm::new(batch, fout, fin, false, true).run(x, w, bias, out, false, GemmKernel::Tiled)
}

struct LinearKMajorBackward {
    /// The input [B, in] itself: the weight gradient's A operand, K-major for that product.
    x: Tensor,
    has_bias: bool,
}
impl Backward for LinearKMajorBackward {
    fn name(&self) -> &'static str {
        "linear_k_major"
    }
    fn backward(&self, inputs: &[Tensor], g: &Tensor, grads: &mut GradSink) -> Result<()> {
        let w_t = &inputs[1];
        let (fin, fout) = (w_t.dims()[0], w_t.dims()[1]);
        let batch = self.x.dims()[0];
        // dWᵀ [in, out] = xᵀ · g: x stored [B, in] and g [B, out] both have K = B outermost.
        grads.accumulate_with(w_t, |into| product(&self.x, g, Gemm::new(fin, fout, batch, true, false), into))?;
        if self.has_bias {
            let b = &inputs[2];
            grads.accumulate_with(b, |into| reduce::sum_axis_into(g, 1, batch, fout, 1.0, into))?;
        }
        Ok(())
    }
}

/// `y = x·W + b` (`linear` with its weight stored transposed) from K-major operands, for an
/// input built on the host that needs no gradient (the head fit's cached features): `x_t` is
/// xᵀ [in, B], `w_t` is W stored [in, out] (`linear`'s weight transposed) and `x` [B, in]
/// the same input untransposed, for the weight gradient. Both products then have K outermost
/// in both operands, the tiled vec4 kernel's layout, which runs the head fit's
/// [256, 1 920]·[1 920, 128] product at 2.5× the NT-dot kernel `linear` takes (PERFORMANCE.md,
/// thirteenth round). The caller guarantees that `x_t` is `x` transposed.
pub fn linear_k_major(x: &Tensor, x_t: &Tensor, w_t: &Tensor, b: Option<&Tensor>) -> Result<Tensor> {
    x.check_same_gpu(w_t, "linear_k_major")?;
    x.check_same_gpu(x_t, "linear_k_major")?;
    let (batch, fin) = dims2("linear_k_major", "input", x)?;
    expect_shape("linear_k_major", "transposed input", x_t, &[fin, batch])?;
    let (win, fout) = dims2("linear_k_major", "transposed weight", w_t)?;
    if fin != win {
        return Err(Error::shape(
            "linear_k_major",
            format!("input {} has {fin} features but weight {} expects {win}", x.shape(), w_t.shape()),
        ));
    }
    if x.requires_grad() || x_t.requires_grad() {
        return Err(Error::InvalidArgument(
            "linear_k_major computes no gradient for its input: pass an input that needs none".into(),
        ));
    }
    if let Some(b) = b {
        expect_shape("linear_k_major", "bias", b, &[fout])?;
    }
    let out = Tensor::uninit(x.gpu(), [batch, fout])?;
    let bias = b.map_or(Bias::None, Bias::PerColumn);
    Gemm::new(batch, fout, fin, true, false).run(x_t, w_t, bias, &out, false, GemmKernel::Tiled)?;
    let mut inputs = vec![x_t, w_t];
    if let Some(b) = b {
        inputs.push(b);
    }
    let x = x.clone();
    Ok(record(out, &inputs, || Box::new(LinearKMajorBackward { x, has_bias: b.is_some() })))
}
