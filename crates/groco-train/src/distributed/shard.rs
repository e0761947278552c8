//! Each rank's share of an epoch, with `torch.utils.data.DistributedSampler`'s semantics: every rank
//! draws from the same seed-driven permutation; the samples still to do are padded (by repeating
//! the permutation's start) to a multiple of the world size and dealt out in turn, so every rank has the same
//! number of steps and, together, the ranks' first k batches are the permutation's first
//! k · batch · world samples. A run's position is therefore a number of samples, which lets a run
//! resume with another world size.

/// Rank `rank`'s samples of `order` after the first `consumed` (padded to a multiple of `world`).
pub fn rank_shard(order: &[usize], consumed: usize, world: usize, rank: usize) -> Vec<usize> {
    assert!(world > 0 && rank < world, "rank {rank} of {world}");
    let left = order.len().saturating_sub(consumed);
    if left == 0 {
        return Vec::new();
    }
    // Padded from the permutation's start, as DistributedSampler pads it: the same samples whether
    // the run went straight through or resumed at `consumed`.
    let padded_len = left.div_ceil(world) * world;
    (rank..padded_len).step_by(world).map(|i| order[(consumed + i) % order.len()]).collect()
}

/// Steps (batches of `batch` per rank, the last partial one dropped) of an epoch of `len` samples
/// once `consumed` are done.
pub fn steps_left(len: usize, consumed: usize, world: usize, batch: usize) -> usize {
    len.saturating_sub(consumed).div_ceil(world) / batch.max(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_rank_takes_the_order_as_it_is() {
        let order: Vec<usize> = vec![4, 2, 0, 3, 1];
        assert_eq!(rank_shard(&order, 0, 1, 0), order);
        assert_eq!(rank_shard(&order, 2, 1, 0), vec![0, 3, 1]);
        assert_eq!(steps_left(5, 0, 1, 2), 2);
    }

    #[test]
    fn ranks_deal_the_order_in_turn_padded_from_its_start() {
        let order: Vec<usize> = (10..17).collect(); // 7 samples, 3 ranks -> padded to 9
        let shards: Vec<Vec<usize>> = (0..3).map(|r| rank_shard(&order, 0, 3, r)).collect();
        assert_eq!(shards, vec![vec![10, 13, 16], vec![11, 14, 10], vec![12, 15, 11]]);
        assert_eq!(steps_left(7, 0, 3, 2), 1);
        // Disjoint before the padding, and every sample seen.
        let mut all: Vec<usize> = shards.concat();
        all.sort();
        all.dedup();
        assert_eq!(all, order);
    }

    #[test]
    fn the_ranks_first_batches_are_the_orders_first_samples_whatever_the_world_size() {
        let order: Vec<usize> = (0..40).rev().collect();
        let (batch, steps) = (3, 2);
        for world in 1..5 {
            let mut seen: Vec<usize> =
                (0..world).flat_map(|r| rank_shard(&order, 0, world, r)[..steps * batch].to_vec()).collect();
            seen.sort();
            let mut want = order[..steps * batch * world].to_vec();
            want.sort();
            assert_eq!(seen, want, "world {world}");
        }
        // Resuming at that position with another world size continues with the next samples.
        let consumed = steps * batch * 2;
        let next: Vec<usize> = (0..3).flat_map(|r| rank_shard(&order, consumed, 3, r)[..batch].to_vec()).collect();
        let mut next_sorted = next.clone();
        next_sorted.sort();
        let mut want = order[consumed..consumed + 3 * batch].to_vec();
        want.sort();
        assert_eq!(next_sorted, want);
    }

    #[test]
    fn a_resumed_epoch_deals_the_same_samples_as_a_straight_one() {
        let order: Vec<usize> = (0..7).map(|i| (i * 3) % 7).collect();
        for world in 1..4 {
            for rank in 0..world {
                let straight = rank_shard(&order, 0, world, rank);
                for k in 0..straight.len() {
                    assert_eq!(
                        rank_shard(&order, k * world, world, rank),
                        straight[k..],
                        "world {world} rank {rank} at {k}"
                    );
                }
            }
        }
    }
}
