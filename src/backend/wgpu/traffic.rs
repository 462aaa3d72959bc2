//! [`PlanTraffic`]: what one forward of a prepared GPU plan records and moves, known when the
//! plan is prepared (nothing is counted at run time).

/// The dispatches of one forward, the bytes it sends to and reads back from the device, and
/// the bytes its kernels bind.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PlanTraffic {
    /// Plan nodes.
    pub nodes: usize,
    /// Dispatches one forward records (one per node: every node is one kernel launch).
    pub dispatches: usize,
    /// Dispatches one detection records (the network without the heads it evaluates at the
    /// peaks, the peak search, the heads at the peaks); `None` before the plan's first detection.
    pub detector_dispatches: Option<usize>,
    /// Bytes written to the device per forward: the input tensor.
    pub upload_bytes: u64,
    /// Bytes `run` reads back (and `confidence` with dense heads): the three maps.
    pub dense_readback_bytes: u64,
    /// Batch items of the plan.
    pub batch: usize,
    /// Bytes of one peak's record in the detector's read-back: x, y, confidence, the angle
    /// logits and the width.
    pub peak_record_bytes: u64,
    /// Per node in plan order: bytes of the storage buffers its dispatch binds, each distinct
    /// buffer once (weights, inputs, output; a writer at a channel offset counts its whole
    /// wider value). An estimate of memory traffic: each bound byte moved once, caches and
    /// re-reads not counted.
    pub bound_bytes_per_node: Vec<u64>,
}

impl PlanTraffic {
    /// Bytes a detection of `peaks` peaks reads back (`grasp_points`): per batch item its count
    /// of peaks found and `peaks` records.
    pub fn detector_readback_bytes(&self, peaks: usize) -> u64 {
        self.batch as u64 * (4 + peaks as u64 * self.peak_record_bytes)
    }

    /// The bytes bound by every dispatch of one forward.
    pub fn bound_bytes(&self) -> u64 {
        self.bound_bytes_per_node.iter().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::PlanTraffic;

    #[test]
    fn detector_bytes_count_each_item_and_each_peak() {
        let t = PlanTraffic {
            nodes: 3,
            dispatches: 3,
            detector_dispatches: Some(6),
            upload_bytes: 12,
            dense_readback_bytes: 1000,
            batch: 2,
            peak_record_bytes: 160,
            bound_bytes_per_node: vec![10, 20, 30],
        };
        assert_eq!(t.detector_readback_bytes(0), 8);
        assert_eq!(t.detector_readback_bytes(5), 2 * (4 + 5 * 160));
        assert_eq!(t.bound_bytes(), 60);
    }
}
