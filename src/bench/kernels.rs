//! `trigrasp bench kernels`: times each kernel family on representative GNAC layer shapes, on
//! the GPU adapter, for its CPU twin and (convolutions) on the native CPU backend, and reports
//! milliseconds and GFLOP/s.

use super::{filled, Spread};
use crate::backend::native::{conv2d_native_into, ConvCall, ConvScratch, NativeOptions};
use crate::backend::reference::conv2d::conv2d_cpu_into;
use crate::backend::reference::pointwise::softmax_channels_cpu;
use crate::backend::reference::pool::{global_avg_pool_cpu, max_pool2d_cpu};
use crate::backend::reference::resize::resize_bilinear_cpu;
use crate::backend::wgpu::ops::conv2d::{conv2d_gpu, GpuConv2dWeights};
use crate::backend::wgpu::ops::pointwise::softmax_channels_gpu;
use crate::backend::wgpu::ops::pool::{global_avg_pool_gpu, max_pool2d_gpu};
use crate::backend::wgpu::ops::resize::resize_bilinear_gpu;
use crate::backend::wgpu::{
    submit, ConvKernel, ConvMode, GpuContext, GpuError, GpuPrecision, GpuTensor, PreparedDispatch,
};
use crate::ops::conv2d::{Conv2dSpec, Conv2dWeights};
use crate::ops::pool::MaxPoolSpec;
use crate::ops::resize::{CornerAlignment, ResizeSpec};
use crate::ops::OpError;
use crate::ops::{Activation, ChannelOffset};
use crate::tensor::{Shape, Tensor};

/// How long to measure.
#[derive(Clone, Copy, Debug)]
pub struct BenchConfig {
    /// Timed repetitions per kernel (after one untimed warm-up that compiles the pipeline).
    pub repeats: usize,
    /// Also time the CPU twins.
    pub cpu_twins: Option<usize>,
    /// The storage precision of the GPU kernels.
    pub precision: GpuPrecision,
}

/// One measured kernel.
#[derive(Clone, Debug)]
pub struct BenchRow {
    /// Kernel and layer description.
    pub name: String,
    /// Input shape.
    pub input: Shape,
    /// Floating-point operations of one run (2 per multiply-accumulate).
    pub flops: u64,
    /// Median GPU milliseconds, when a GPU context was given.
    pub gpu_ms: Option<f64>,
    /// Median CPU-twin milliseconds, when measured.
    pub cpu_ms: Option<f64>,
    /// Median native-CPU milliseconds, for kernels the native backend implements itself.
    pub native_ms: Option<f64>,
}

impl BenchRow {
    /// GFLOP/s at `ms`.
    pub fn gflops(&self, ms: f64) -> f64 {
        super::gflops(self.flops, ms)
    }
}

fn median_ms<E: Into<GpuError>>(
    repeats: usize,
    mut run: impl FnMut() -> Result<(), E>,
) -> Result<f64, GpuError> {
    Ok(Spread::measure(repeats, || run().map_err(Into::into))?.median_ms)
}

/// Runs a case on the CPU (the twin or the native kernel).
type CpuRun = Box<dyn Fn(&Tensor) -> Result<(), OpError>>;
/// Prepares a case's dispatch on the GPU, with the tensors it writes.
type GpuPrepare =
    Box<dyn Fn(&GpuContext, &GpuTensor) -> Result<(PreparedDispatch, Vec<GpuTensor>), GpuError>>;

/// One benchmark case: how to run it on the CPU and how to prepare it on the GPU.
struct Case {
    name: String,
    input: Shape,
    flops: u64,
    cpu: CpuRun,
    native: Option<CpuRun>,
    gpu: GpuPrepare,
}

/// The cases of one convolution layer: on the kernel [`ConvKernel::of`] gives it under
/// [`ConvMode::Direct`], and for a dense layer also as an implicit GEMM (`[gemm]`; its native
/// and CPU-twin columns are the direct row's).
fn conv_cases(name: &str, spec: Conv2dSpec, input: Shape) -> Result<Vec<Case>, GpuError> {
    let direct = ConvKernel::of(&spec, ConvMode::Direct);
    let mut cases = vec![conv_case(
        &format!("{name} [{}]", direct.name()),
        spec,
        input,
        ConvMode::Direct,
        true,
    )?];
    if ConvKernel::of(&spec, ConvMode::Gemm) == ConvKernel::Gemm {
        cases.push(conv_case(&format!("{name} [gemm]"), spec, input, ConvMode::Gemm, false)?);
    }
    Ok(cases)
}

fn conv_case(
    name: &str,
    spec: Conv2dSpec,
    input: Shape,
    mode: ConvMode,
    with_native: bool,
) -> Result<Case, GpuError> {
    let out = spec.output_shape(input)?;
    let weights = Conv2dWeights {
        weight: filled(Shape::new(1, 1, 1, spec.weight_len())).into_vec(),
        bias: vec![0.1; spec.out_channels],
    };
    let cpu_weights = weights.clone();
    let native_weights = weights.clone();
    let native = move |x: &Tensor| {
        let mut y = Tensor::zeros(out);
        let mut scratch = ConvScratch::default();
        let call = ConvCall {
            input: x,
            weights: &native_weights,
            spec: &spec,
            residual: None,
            out: &mut y,
            offset: ChannelOffset(0),
        };
        conv2d_native_into(call, &mut scratch, NativeOptions::default(), None)
    };
    Ok(Case {
        name: format!("conv2d {name}"),
        input,
        flops: 2 * spec.macs(input)?,
        cpu: Box::new(move |x| {
            let mut y = Tensor::zeros(out);
            conv2d_cpu_into(x, &cpu_weights, &spec, None, &mut y, ChannelOffset(0))
        }),
        native: with_native.then(|| Box::new(native) as CpuRun),
        gpu: Box::new(move |ctx, x| {
            let w = GpuConv2dWeights::with_mode(ctx, spec, &weights, x.precision, mode)?;
            let y = GpuTensor::new(ctx, out, x.precision)?;
            let d = conv2d_gpu(ctx, x, &w, None, &y, ChannelOffset(0))?;
            Ok((d, vec![y]))
        }),
    })
}

fn cases() -> Result<Vec<Case>, GpuError> {
    let relu = Activation::Relu;
    let convs = [
        (
            "stem 3x3/2 3->32",
            Conv2dSpec::new(3, 32, 3).stride(2).padding(1).activation(Activation::Relu6),
            Shape::new(1, 3, 320, 320),
        ),
        (
            "1x1 24->144",
            Conv2dSpec::new(24, 144, 1).activation(Activation::Relu6),
            Shape::new(1, 24, 80, 80),
        ),
        (
            "depthwise 3x3 144",
            Conv2dSpec::new(144, 144, 3).groups(144).padding(1).activation(Activation::Relu6),
            Shape::new(1, 144, 80, 80),
        ),
        (
            "aspp 1x1 320->256",
            Conv2dSpec::new(320, 256, 1).activation(relu),
            Shape::new(1, 320, 20, 20),
        ),
        (
            "aspp 3x3 rate 6 320->256",
            Conv2dSpec::new(320, 256, 3).dilation(6).padding(6).activation(relu),
            Shape::new(1, 320, 20, 20),
        ),
        (
            "head 3x3 304->64",
            Conv2dSpec::new(304, 64, 3).padding(1).activation(relu),
            Shape::new(1, 304, 80, 80),
        ),
    ];
    let mut cases = Vec::new();
    for (name, spec, input) in convs {
        cases.extend(conv_cases(name, spec, input)?);
    }
    let up = ResizeSpec { out_h: 320, out_w: 320, alignment: CornerAlignment::HalfPixel };
    cases.push(Case {
        name: "resize bilinear x4".into(),
        input: Shape::new(1, 36, 80, 80),
        flops: 36 * 320 * 320 * 8,
        cpu: Box::new(move |x| resize_bilinear_cpu(x, &up).map(drop)),
        native: None,
        gpu: Box::new(move |ctx, x| {
            let y = GpuTensor::new(ctx, up.output_shape(x.shape)?, x.precision)?;
            Ok((resize_bilinear_gpu(ctx, x, &up, &y, ChannelOffset(0))?, vec![y]))
        }),
    });
    cases.push(Case {
        name: "softmax over 2 channels".into(),
        input: Shape::new(1, 2, 320, 320),
        flops: 2 * 320 * 320 * 6,
        cpu: Box::new(|x| {
            softmax_channels_cpu(x);
            Ok(())
        }),
        native: None,
        gpu: Box::new(|ctx, x| {
            let y = GpuTensor::new(ctx, x.shape, x.precision)?;
            Ok((softmax_channels_gpu(ctx, x, &y)?, vec![y]))
        }),
    });
    cases.push(Case {
        name: "global average pool".into(),
        input: Shape::new(1, 320, 20, 20),
        flops: 320 * 400,
        cpu: Box::new(|x| {
            global_avg_pool_cpu(x);
            Ok(())
        }),
        native: None,
        gpu: Box::new(|ctx, x| {
            let y = GpuTensor::new(ctx, Shape::new(1, x.shape.c, 1, 1), x.precision)?;
            Ok((global_avg_pool_gpu(ctx, x, &y)?, vec![y]))
        }),
    });
    let pool = MaxPoolSpec { kernel: 3, stride: 2, padding: 1 };
    cases.push(Case {
        name: "max pool 3x3/2".into(),
        input: Shape::new(1, 64, 160, 160),
        flops: 64 * 80 * 80 * 9,
        cpu: Box::new(move |x| max_pool2d_cpu(x, &pool).map(drop)),
        native: None,
        gpu: Box::new(move |ctx, x| {
            let y = GpuTensor::new(ctx, pool.output_shape(x.shape)?, x.precision)?;
            Ok((max_pool2d_gpu(ctx, x, &pool, &y, ChannelOffset(0))?, vec![y]))
        }),
    });
    Ok(cases)
}

/// Runs every case on `gpu` (when given) and, when asked, on the CPU twins.
pub fn bench_kernels(
    gpu: Option<&GpuContext>,
    config: BenchConfig,
) -> Result<Vec<BenchRow>, GpuError> {
    let mut rows = Vec::new();
    for case in cases()? {
        let input = filled(case.input);
        let gpu_ms = match gpu {
            Some(ctx) => {
                let x = GpuTensor::upload(ctx, &input, config.precision)?;
                let (dispatch, _outputs) = (case.gpu)(ctx, &x)?;
                submit(ctx, &[&dispatch])?; // compiles the pipeline
                Some(median_ms(config.repeats, || submit(ctx, &[&dispatch]))?)
            }
            None => None,
        };
        let cpu_ms = match config.cpu_twins {
            Some(repeats) => Some(median_ms(repeats, || (case.cpu)(&input))?),
            None => None,
        };
        let native_ms = match &case.native {
            Some(run) => {
                run(&input)?;
                Some(median_ms(config.repeats, || run(&input))?)
            }
            None => None,
        };
        rows.push(BenchRow {
            name: case.name,
            input: case.input,
            flops: case.flops,
            gpu_ms,
            cpu_ms,
            native_ms,
        });
    }
    Ok(rows)
}
