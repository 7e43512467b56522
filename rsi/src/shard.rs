//! One shard of a batch job (an evaluation, a collection), for running it on many
//! machines: `index` of `count`, from 0. What a shard owns never changes a job's own
//! numbering or seeds, so the shards' results merge into the one-machine result.

/// Shard `index` of `count`; only [`Shard::new`] makes one, so it always exists.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    index: u32,
    count: u32,
}

impl Shard {
    /// A shard that exists (`index < count`), or why not.
    pub fn new(index: u32, count: u32) -> Result<Shard, String> {
        if count == 0 || index >= count {
            return Err(format!("shard {index} of {count} does not exist: expected an index below the count"));
        }
        Ok(Shard { index, count })
    }

    /// This shard, from 0.
    pub fn index(&self) -> u32 {
        self.index
    }

    /// Shards in all.
    pub fn count(&self) -> u32 {
        self.count
    }

    /// Whether job `job` of a round-robin split is this shard's (an evaluation's trials;
    /// the rule [`record::evaluation::shards`] merges by).
    pub fn owns(&self, job: usize) -> bool {
        record::evaluation::shards::owns(self.index, self.count, job)
    }

    /// This shard's contiguous block of `n` items (items `[start, end)`): the first
    /// `n % count` shards get one more, so that blocks in shard order are the items in order.
    pub fn block(&self, n: usize) -> std::ops::Range<usize> {
        let (count, index) = (self.count as usize, self.index as usize);
        let (size, extra) = (n / count, n % count);
        let start = index * size + index.min(extra);
        start..start + size + usize::from(index < extra)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_cover_every_item_once_in_order() {
        for n in 0..20 {
            for count in 1..7 {
                let items: Vec<usize> = (0..count).flat_map(|i| Shard::new(i, count).unwrap().block(n)).collect();
                assert_eq!(items, (0..n).collect::<Vec<_>>(), "{n} items, {count} shards");
            }
        }
        assert!(Shard::new(3, 3).unwrap_err().contains("shard 3 of 3"));
    }
}
