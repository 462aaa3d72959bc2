//! Dispatch geometry: every kernel indexes a flat range of invocations, laid out on a 2-D grid
//! of workgroups so that it stays within the 65,535-per-dimension limit.

/// Invocations per workgroup of every trigrasp kernel (`@workgroup_size(64)`).
pub const WORKGROUP_SIZE: u32 = 64;

/// A workgroup grid covering `invocations` flat invocation indices.
///
/// Kernels compute their flat index as
/// `(workgroup_id.y * num_workgroups.x + workgroup_id.x) * 64 + local_index`
/// and return when it is past the end.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dispatch {
    /// Workgroups along x.
    pub x: u32,
    /// Workgroups along y.
    pub y: u32,
}

impl Dispatch {
    /// The smallest grid with at most `max_per_dimension` workgroups along each axis that
    /// covers `invocations` invocations.
    pub fn covering(invocations: u64, max_per_dimension: u32) -> Self {
        let groups = invocations.div_ceil(u64::from(WORKGROUP_SIZE)).max(1);
        let max = u64::from(max_per_dimension.max(1));
        let x = groups.min(max);
        let y = groups.div_ceil(x);
        Self { x: x as u32, y: y as u32 }
    }

    /// Number of invocations the grid launches (at least the number asked for).
    pub fn invocations(&self) -> u64 {
        u64::from(self.x) * u64::from(self.y) * u64::from(WORKGROUP_SIZE)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_dispatch_is_one_row() {
        assert_eq!(Dispatch::covering(1, 65535), Dispatch { x: 1, y: 1 });
        assert_eq!(Dispatch::covering(65, 65535), Dispatch { x: 2, y: 1 });
    }

    #[test]
    fn large_dispatch_wraps_into_y_and_covers_everything() {
        let n = 65535u64 * 64 * 3 + 17;
        let d = Dispatch::covering(n, 65535);
        assert!(d.x <= 65535 && d.y <= 65535);
        assert_eq!(d.y, 4);
        assert!(d.invocations() >= n);
    }
}
