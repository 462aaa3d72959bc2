//! The human-readable table of `trigrasp bench model` (`--json` prints the report itself).

use super::report::{ModelBenchReport, PEAKS_TIMED};

impl std::fmt::Display for ModelBenchReport {
    /// The human-readable table of `trigrasp bench model`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [n, c, h, w] = self.input_shape;
        writeln!(
            f,
            "model {} ({}), input [{n}, {c}, {h}, {w}] from {}, {:.2} GMAC",
            self.model_id,
            self.weights,
            self.input,
            self.macs as f64 / 1e9
        )?;
        writeln!(f, "cpu: {}", self.cpu_kernels)?;
        if let Some(g) = &self.gemm {
            writeln!(
                f,
                "gemm peak: {0}x{0}x{0} sgemm on {1} threads ({4} kernels): {2:.2} ms, {3:.1} GFLOP/s",
                g.size, g.threads, g.spread.median_ms, g.gflops, g.kernels
            )?;
        }
        if let Some(g) = &self.amx_gemm {
            writeln!(
                f,
                "amx peak: {0}x{0}x{0} bf16 product on {1} threads ({4}): {2:.2} ms, {3:.1} GFLOP/s",
                g.size, g.threads, g.spread.median_ms, g.gflops, g.kernels
            )?;
        }
        let share = |s: Option<f64>| s.map_or("-".into(), |s| format!("{:.0}%", 100.0 * s));
        writeln!(
            f,
            "{:<28} {:>9} {:>9} {:>9} {:>9} {:>5} {:>8} {:>8}",
            "backend", "median ms", "min", "max", "p90", "runs", "GFLOP/s", "of peak"
        )?;
        for b in &self.backends {
            let s = &b.spread;
            writeln!(
                f,
                "{:<28} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>5} {:>8.1} {:>8}",
                b.description,
                s.median_ms,
                s.min_ms,
                s.max_ms,
                s.p90_ms,
                s.runs,
                b.forward_gflops,
                share(b.forward_share_of_gemm_peak)
            )?;
            if let Some(p) = &b.heads_at_peaks {
                let name = format!("  heads at {PEAKS_TIMED} peaks");
                writeln!(
                    f,
                    "{name:<28} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>5}",
                    p.median_ms, p.min_ms, p.max_ms, p.p90_ms, p.runs
                )?;
            }
            for t in &b.batches {
                writeln!(
                    f,
                    "  batch {}: forward {:.2} ms ({:.1} images/s), detector {:.2} ms ({:.1} images/s)",
                    t.batch,
                    t.forward.median_ms,
                    t.forward_images_per_s,
                    t.detector.median_ms,
                    t.detector_images_per_s
                )?;
            }
        }
        for (b, t) in self.backends.iter().filter_map(|b| b.traffic.as_ref().map(|t| (b, t))) {
            let mb = |bytes: u64| bytes as f64 / 1e6;
            writeln!(
                f,
                "one forward on {}: {} dispatches ({} nodes; a detection {}), {:.3} MB uploaded, \
                 {:.3} MB read back by a forward, {:.3} MB by the detector (heads at \
                 {PEAKS_TIMED} peaks); its kernels bind {:.1} MB ({:.2} GB/s at the median \
                 forward)",
                b.description,
                t.dispatches,
                t.nodes,
                t.detector_dispatches.map_or("not run".to_string(), |d| format!("{d} dispatches")),
                mb(t.upload_bytes),
                mb(t.dense_readback_bytes),
                mb(t.detector_readback_bytes),
                mb(t.bound_bytes),
                t.bound_gb_per_s
            )?;
        }
        for (b, stages) in
            self.backends.iter().filter_map(|b| b.detector_stages.as_ref().map(|s| (b, s)))
        {
            let total: f64 = stages.iter().map(|s| s.ms).sum();
            let clock = b.profile_clock.as_deref().unwrap_or("?");
            writeln!(f, "detector's inference by stage on {} (mean of profiled runs, {total:.2} ms in all; {clock}):", b.description)?;
            for s in stages {
                writeln!(f, "  {:<34} {:>8.2} ms {:>5.1}%", s.stage, s.ms, 100.0 * s.ms / total)?;
            }
        }
        for b in &self.backends {
            if let Some(why) = &b.no_profile {
                writeln!(f, "no node table on {}: {why}", b.description)?;
            }
        }
        for (b, nodes) in
            self.backends.iter().filter_map(|b| b.detector_nodes.as_ref().map(|n| (b, n)))
        {
            writeln!(f, "the same on {}, node by node:", b.description)?;
            for s in nodes {
                match s.bound_bytes {
                    Some(bytes) => writeln!(
                        f,
                        "  {:<60} {:>8.3} ms {:>9.2} MB bound {:>7.2} GB/s",
                        s.stage,
                        s.ms,
                        bytes as f64 / 1e6,
                        bytes as f64 / (s.ms * 1e6)
                    )?,
                    None => writeln!(f, "  {:<60} {:>8.3} ms", s.stage, s.ms)?,
                }
            }
        }
        for (b, layers) in
            self.backends.iter().filter_map(|b| b.conv_layers.as_ref().map(|l| (b, l)))
        {
            writeln!(
                f,
                "conv layers alone on {}: {:.2} ms, {:.1} GFLOP/s, {} of the GEMM peak",
                b.description,
                layers.total_ms,
                layers.gflops,
                share(layers.share_of_gemm_peak)
            )?;
            for g in &layers.groups {
                writeln!(
                    f,
                    "  {:<10} {:>3} layers {:>7.2} GMAC {:>8.2} ms {:>7.1} GFLOP/s",
                    g.name,
                    g.layers,
                    g.macs as f64 / 1e9,
                    g.ms,
                    g.gflops
                )?;
            }
        }
        Ok(())
    }
}
