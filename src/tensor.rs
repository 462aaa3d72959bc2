//! Host tensors: dense NCHW `f32` arrays, the currency between image decoding, the backends and
//! grasp decoding.

use thiserror::Error;

/// A shape in NCHW order: batch, channels, height, width.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Shape {
    /// Batch: items.
    pub n: usize,
    /// Channels.
    pub c: usize,
    /// Height, pixels (rows).
    pub h: usize,
    /// Width, pixels (columns).
    pub w: usize,
}

impl Shape {
    /// Builds a shape from its four extents.
    pub const fn new(n: usize, c: usize, h: usize, w: usize) -> Self {
        Self { n, c, h, w }
    }

    /// Number of elements.
    pub const fn len(&self) -> usize {
        self.n * self.c * self.h * self.w
    }

    /// True when the shape holds no element.
    pub const fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Elements in one spatial plane (h * w).
    pub const fn plane(&self) -> usize {
        self.h * self.w
    }

    /// Linear index of element (n, c, y, x).
    #[inline]
    pub const fn index(&self, n: usize, c: usize, y: usize, x: usize) -> usize {
        ((n * self.c + c) * self.h + y) * self.w + x
    }
}

impl std::fmt::Display for Shape {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "[{}, {}, {}, {}]", self.n, self.c, self.h, self.w)
    }
}

/// Errors when building a tensor from parts.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum TensorError {
    /// The data's length is not the shape's element count.
    #[error("tensor data holds {actual} values but shape {shape} needs {expected}")]
    LengthMismatch {
        /// The shape given.
        shape: Shape,
        /// Values the shape needs.
        expected: usize,
        /// Values given.
        actual: usize,
    },
    /// Stacking was asked of no tensors.
    #[error("cannot stack an empty list of tensors")]
    EmptyStack,
    /// Tensors to stack differ in channels, height or width.
    #[error("cannot stack a tensor of shape {actual} onto tensors of shape {expected}")]
    StackMismatch {
        /// The first tensor's shape.
        expected: Shape,
        /// The shape of the first one that differs.
        actual: Shape,
    },
    /// A batch item past the tensor's batch size was asked for.
    #[error("batch item {item} requested of a tensor of shape {shape}")]
    ItemOutOfRange {
        /// The item asked for.
        item: usize,
        /// The tensor's shape.
        shape: Shape,
    },
}

/// A dense NCHW tensor of `f32` in host memory.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    shape: Shape,
    data: Vec<f32>,
}

impl Tensor {
    /// A tensor of zeros.
    pub fn zeros(shape: Shape) -> Self {
        Self { shape, data: vec![0.0; shape.len()] }
    }

    /// A deterministic, non-trivial fill in [-1, 1): an input for timing runs.
    pub fn pattern(shape: Shape) -> Self {
        let data = (0..shape.len()).map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0).collect();
        Self { shape, data }
    }

    /// Wraps `data` (NCHW order) as a tensor of `shape`.
    pub fn from_vec(shape: Shape, data: Vec<f32>) -> Result<Self, TensorError> {
        if data.len() != shape.len() {
            return Err(TensorError::LengthMismatch {
                shape,
                expected: shape.len(),
                actual: data.len(),
            });
        }
        Ok(Self { shape, data })
    }

    /// The tensor's shape.
    pub fn shape(&self) -> Shape {
        self.shape
    }

    /// The values, NCHW order.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// The values, mutable, NCHW order.
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }

    /// Consumes the tensor, returning its values.
    pub fn into_vec(self) -> Vec<f32> {
        self.data
    }

    /// Value at (n, c, y, x).
    #[inline]
    pub fn at(&self, n: usize, c: usize, y: usize, x: usize) -> f32 {
        self.data[self.shape.index(n, c, y, x)]
    }

    /// The tensors' batch items one after the other: `[sum n, C, H, W]` from tensors that agree
    /// on C, H and W (the batch of a batched run).
    pub fn stack(tensors: &[&Tensor]) -> Result<Self, TensorError> {
        let first = tensors.first().ok_or(TensorError::EmptyStack)?.shape;
        let mut data = Vec::with_capacity(tensors.iter().map(|t| t.data.len()).sum());
        let mut n = 0;
        for t in tensors {
            let s = t.shape;
            if (s.c, s.h, s.w) != (first.c, first.h, first.w) {
                return Err(TensorError::StackMismatch { expected: first, actual: s });
            }
            n += s.n;
            data.extend_from_slice(&t.data);
        }
        Ok(Self { shape: Shape { n, ..first }, data })
    }

    /// Batch item `item` alone, as a `[1, C, H, W]` tensor.
    pub fn item(&self, item: usize) -> Result<Self, TensorError> {
        let s = self.shape;
        if item >= s.n {
            return Err(TensorError::ItemOutOfRange { item, shape: s });
        }
        let len = s.c * s.h * s.w;
        let data = self.data[item * len..(item + 1) * len].to_vec();
        Ok(Self { shape: Shape { n: 1, ..s }, data })
    }

    /// One channel plane of one batch item, `h * w` values in row-major order.
    pub fn plane(&self, n: usize, c: usize) -> &[f32] {
        let start = self.shape.index(n, c, 0, 0);
        &self.data[start..start + self.shape.plane()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_is_nchw_row_major() {
        let s = Shape::new(2, 3, 4, 5);
        assert_eq!(s.index(0, 0, 0, 1), 1);
        assert_eq!(s.index(0, 0, 1, 0), 5);
        assert_eq!(s.index(0, 1, 0, 0), 20);
        assert_eq!(s.index(1, 0, 0, 0), 60);
        assert_eq!(s.len(), 120);
    }

    #[test]
    fn from_vec_checks_length() {
        let err = Tensor::from_vec(Shape::new(1, 1, 2, 2), vec![0.0; 3]).unwrap_err();
        assert_eq!(
            err,
            TensorError::LengthMismatch { shape: Shape::new(1, 1, 2, 2), expected: 4, actual: 3 }
        );
    }

    #[test]
    fn stack_then_item_gives_each_tensor_back() {
        let a = Tensor::pattern(Shape::new(1, 2, 3, 4));
        let b =
            Tensor::from_vec(Shape::new(2, 2, 3, 4), (0..48).map(|i| i as f32).collect()).unwrap();
        let s = Tensor::stack(&[&a, &b]).unwrap();
        assert_eq!(s.shape(), Shape::new(3, 2, 3, 4));
        assert_eq!(s.item(0).unwrap(), a);
        assert_eq!(s.item(1).unwrap(), b.item(0).unwrap());
        assert_eq!(s.item(2).unwrap().data(), &b.data()[24..]);
        assert!(matches!(s.item(3), Err(TensorError::ItemOutOfRange { .. })));
        assert_eq!(Tensor::stack(&[]), Err(TensorError::EmptyStack));
        let c = Tensor::zeros(Shape::new(1, 2, 3, 5));
        assert!(matches!(Tensor::stack(&[&a, &c]), Err(TensorError::StackMismatch { .. })));
    }
}
