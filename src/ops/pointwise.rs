//! Softmax over channels, sigmoid, elementwise add: the one check both halves share.

use super::OpError;

/// Checks that two tensors of an elementwise op have one shape (shared by the twin and the
/// GPU kernel).
pub(crate) fn check_same(
    op: &'static str,
    a: crate::tensor::Shape,
    b: crate::tensor::Shape,
) -> Result<(), OpError> {
    if a != b {
        return Err(OpError::Shape { op, detail: format!("shapes {a} and {b} differ") });
    }
    Ok(())
}
