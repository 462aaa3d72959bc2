//! How a batch of passes is split into runs of the network: powers of two, so that an engine
//! keeps few prepared plans (one per run size).

/// The run sizes [`Detector::run_batch`](super::Detector::run_batch) splits `count` passes
/// into: powers of two, largest first, each at most `max_batch` (e.g. 5 at most 8: 4 and 1; 6 at
/// most 2: 2, 2, 2), so that an engine prepares few plans (one per size, [`run_size_count`]).
pub fn run_sizes(count: usize, max_batch: usize) -> Vec<usize> {
    let cap = 1usize << (usize::BITS - 1 - max_batch.max(1).leading_zeros());
    let mut sizes = Vec::new();
    let mut left = count;
    while left > 0 {
        let size = cap.min(1 << (usize::BITS - 1 - left.leading_zeros()));
        sizes.push(size);
        left -= size;
    }
    sizes
}

/// The different run sizes up to `max_batch` (1, 2, 4, ...): the plans a batching engine keeps.
pub fn run_size_count(max_batch: usize) -> usize {
    (usize::BITS - max_batch.max(1).leading_zeros()) as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_are_powers_of_two_within_the_largest_batch() {
        assert_eq!(run_sizes(0, 8), Vec::<usize>::new());
        assert_eq!(run_sizes(5, 8), vec![4, 1]);
        assert_eq!(run_sizes(7, 8), vec![4, 2, 1]);
        assert_eq!(run_sizes(8, 8), vec![8]);
        assert_eq!(run_sizes(9, 8), vec![8, 1]);
        assert_eq!(run_sizes(6, 2), vec![2, 2, 2]);
        assert_eq!(run_sizes(3, 1), vec![1, 1, 1]);
        assert_eq!(run_sizes(20, 6), vec![4, 4, 4, 4, 4]);
        assert_eq!(run_sizes(3, 0), vec![1, 1, 1]);
        assert_eq!(run_size_count(1), 1);
        assert_eq!(run_size_count(8), 4);
        assert_eq!(run_size_count(32), 6);
        assert_eq!(run_size_count(31), 5);
    }
}
