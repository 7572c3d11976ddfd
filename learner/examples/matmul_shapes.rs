//! Times the candle CPU matmul shapes of one TD3 update (profiling aid for BENCHMARKS.md).
use candle_core::{Device, Tensor};
use std::time::Instant;

fn time(name: &str, flops: f64, f: impl Fn() -> Tensor) {
    for _ in 0..20 {
        f();
    }
    let n = 200;
    let t = Instant::now();
    let c = cpu_ns();
    for _ in 0..n {
        f();
    }
    let s = t.elapsed().as_secs_f64() / n as f64;
    let cs = (cpu_ns() - c) as f64 * 1e-9 / n as f64;
    println!(
        "{name:50} {:8.1} us wall {:6.1} GFLOP/s; {:6.1} GFLOP/s per thread-cpu-s",
        s * 1e6,
        flops / s / 1e9,
        flops / cs / 1e9
    );
}

/// This thread's CPU time in ns (from /proc/thread-self/schedstat), so figures survive a loaded machine.
fn cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
}

fn main() -> candle_core::Result<()> {
    let d = &Device::Cpu;
    let (b, h) = (256usize, 256usize);
    let x = Tensor::randn(0f32, 1., (1, b, h), d)?;
    let x2 = Tensor::randn(0f32, 1., (2, b, h), d)?;
    let x512 = Tensor::randn(0f32, 1., (1, 2 * b, h), d)?;
    let w = Tensor::randn(0f32, 1., (1, h, h), d)?;
    let w2 = Tensor::randn(0f32, 1., (2, h, h), d)?;
    let f = 2.0 * (b * h * h) as f64;
    time("fwd [1,256,256]x[1,256,256]", f, || x.matmul(&w).unwrap());
    use cemd_learner::matmul::matmul;
    time("avx512 fwd [1,256,256]x[1,256,256]", f, || matmul(&x, &w).unwrap());
    time("avx512 fwd [2,256,256]x[2,256,256]", 2.0 * f, || matmul(&x2, &w2).unwrap());
    time("avx512 dW x^T(view) dz [2]", 2.0 * f, || matmul(&x2.t().unwrap(), &x2).unwrap());
    time("avx512 dX dz W^T(view) [2]", 2.0 * f, || matmul(&x2, &w2.t().unwrap()).unwrap());
    time("fwd [2,256,256]x[2,256,256]", 2.0 * f, || x2.matmul(&w2).unwrap());
    time("fwd [1,512,256]x[1,256,256]", 2.0 * f, || x512.matmul(&w).unwrap());
    time("dW x^T(view) dz [2]", 2.0 * f, || x2.t().unwrap().matmul(&x2).unwrap());
    time("dX dz W^T(view) [2]", 2.0 * f, || x2.matmul(&w2.t().unwrap()).unwrap());
    let sa = Tensor::randn(0f32, 1., (b, 18), d)?;
    let sab = sa.unsqueeze(0)?.broadcast_as((2, b, 18))?;
    let w1 = Tensor::randn(0f32, 1., (2, 18, h), d)?;
    let f1 = 2.0 * 2.0 * (b * 18 * h) as f64;
    time("fwd layer1 bcast [2,256,18]x[2,18,256]", f1, || sab.matmul(&w1).unwrap());
    time("dW1 bcast^T [2,18,256]x[2,256,256]", f1, || sab.t().unwrap().matmul(&x2).unwrap());
    let w3 = Tensor::randn(0f32, 1., (2, h, 1), d)?;
    time("fwd out [2,256,256]x[2,256,1]", 2.0 * 2.0 * (b * h) as f64, || x2.matmul(&w3).unwrap());
    let dq = Tensor::randn(0f32, 1., (2, b, 1), d)?;
    time("dX out dq x W3^T [2,256,1]x[2,1,256]", 2.0 * 2.0 * (b * h) as f64, || {
        dq.matmul(&w3.t().unwrap()).unwrap()
    });
    let ones = Tensor::ones((1, 1, b), candle_core::DType::F32, d)?.broadcast_as((2, 1, b))?;
    time("db ones x dz [2,1,256]x[2,256,256]", 2.0 * 2.0 * (b * h) as f64, || ones.matmul(&x2).unwrap());
    Ok(())
}
