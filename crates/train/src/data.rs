//! Data loading that does not stall the step: batches are decoded and augmented on
//! rayon workers by a producer thread that runs ahead of the trainer (a bounded queue of
//! a few batches), and nothing but the batches in flight is held in memory.
//!
//! The order is a function of the seed and the step alone: sample `p = step x batch + j`
//! is item `p mod n` of the permutation of epoch `p / n`, and its augmentation draws
//! from a generator seeded by `(seed, p)`. A resumed run therefore sees exactly the
//! batches an uninterrupted one would have.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use std::sync::mpsc::{Receiver, sync_channel};

/// The generator for sample position `p` of a run seeded `seed`.
pub fn sample_rng(seed: u64, p: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_DA7A);
    rng.set_stream(p);
    rng
}

/// The dataset index of sample position `p` (see the module documentation).
pub fn index_of(seed: u64, n: usize, p: u64) -> usize {
    let epoch = p / n as u64;
    let mut perm: Vec<usize> = (0..n).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0BDE_0F00);
    rng.set_stream(epoch);
    perm.shuffle(&mut rng);
    perm[(p % n as u64) as usize]
}

/// Batches for steps `start..end`, made ahead by a producer thread. `make(step)` builds
/// one batch (and may use rayon inside); an error ends the stream after it is sent.
pub fn prefetch<T, E, F>(start: usize, end: usize, ahead: usize, make: F) -> Receiver<Result<T, E>>
where
    T: Send + 'static,
    E: Send + 'static,
    F: Fn(usize) -> Result<T, E> + Send + 'static,
{
    let (tx, rx) = sync_channel(ahead.max(1));
    std::thread::spawn(move || {
        for step in start..end {
            let b = make(step);
            let failed = b.is_err();
            if tx.send(b).is_err() || failed {
                break;
            }
        }
    });
    rx
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_epoch_visits_every_item_once() {
        let n = 37;
        for epoch in 0..3u64 {
            let mut seen: Vec<usize> = (0..n as u64).map(|j| index_of(9, n, epoch * n as u64 + j)).collect();
            seen.sort_unstable();
            assert_eq!(seen, (0..n).collect::<Vec<_>>());
        }
        // Epochs differ in order.
        let a: Vec<usize> = (0..n as u64).map(|j| index_of(9, n, j)).collect();
        let b: Vec<usize> = (0..n as u64).map(|j| index_of(9, n, n as u64 + j)).collect();
        assert_ne!(a, b);
    }

    #[test]
    fn prefetch_keeps_the_order_and_stops_at_an_error() {
        let rx = prefetch(3, 10, 2, |s| if s == 6 { Err(s) } else { Ok(s * 2) });
        let got: Vec<Result<usize, usize>> = rx.iter().collect();
        assert_eq!(got, vec![Ok(6), Ok(8), Ok(10), Err(6)]);
    }
}
