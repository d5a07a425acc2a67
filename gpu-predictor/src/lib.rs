//! See README.md.

/// The compute device the predictor runs on: CUDA where libtorch sees one, else CPU.
pub fn default_device() -> tch::Device {
    tch::Device::cuda_if_available()
}

#[cfg(test)]
mod tests {
    #[test]
    fn libtorch_runs_a_tensor_op() {
        let a = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
        let b = (&a * 2.0).sum(tch::Kind::Float);
        assert_eq!(b.double_value(&[]), 12.0);
    }
}
