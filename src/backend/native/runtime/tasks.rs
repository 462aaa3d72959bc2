//! How a layer's output pixels split into parallel tasks: [`balanced_tasks`], shared by the
//! channels-last kernels and the planar 1x1 products.

/// `(first pixel, pixels)` of the tasks a layer of `pixels` output pixels runs in on `threads`
/// threads: the fewest that are a multiple of the threads in number and hold at most `most`
/// each, as even as whole `step`s allow (`most` a multiple of `step`). Tasks are claimed as
/// threads come free, so on two threads a 20x20 map (400 pixels) runs as 208 + 192 rather than
/// as fixed 256-pixel tasks, which leave one thread 256 and the other 144.
pub(crate) fn balanced_tasks(
    pixels: usize,
    threads: usize,
    most: usize,
    step: usize,
) -> Vec<(usize, usize)> {
    let steps = pixels.div_ceil(step);
    let threads = threads.max(1);
    let per_round = threads * (most / step).max(1);
    let count = (steps.div_ceil(per_round) * threads).min(steps).max(1);
    let mut first = 0;
    (0..count)
        .map(|i| {
            // The first `steps % count` tasks take one step more.
            let n = (steps / count + usize::from(i < steps % count)) * step;
            let task = (first, n.min(pixels - first));
            first += task.1;
            task
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn balanced_tasks_cover_the_pixels_evenly() {
        for (most, step) in [(128, 16), (256, 16)] {
            for pixels in [1, 15, 16, 17, 100, 400, 1600, 6400, 25600, 25601] {
                for threads in 1..=4 {
                    let tasks = balanced_tasks(pixels, threads, most, step);
                    let what = format!("{pixels} pixels, {threads} threads, at most {most}");
                    let mut next = 0;
                    for &(first, n) in &tasks {
                        assert_eq!(first, next, "{what}: a gap");
                        assert!(n > 0 && n <= most, "{what}: a task of {n}");
                        next += n;
                    }
                    assert_eq!(next, pixels);
                    if pixels.div_ceil(step) >= threads {
                        assert!(tasks.len().is_multiple_of(threads), "{what}: {tasks:?}");
                    }
                    let sizes = tasks.iter().map(|t| t.1.div_ceil(step));
                    let (least, most) = (sizes.clone().min().unwrap(), sizes.max().unwrap());
                    assert!(most - least <= 1, "{what}: {tasks:?}");
                }
            }
        }
        assert_eq!(balanced_tasks(400, 2, 128, 16).len(), 4);
        assert_eq!(balanced_tasks(400, 2, 256, 16), vec![(0, 208), (208, 192)]);
    }
}
