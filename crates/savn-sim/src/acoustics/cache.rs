//! A thread-safe LRU cache under a byte budget. Values are pure functions of their keys, so a
//! hit, a miss, an eviction or a race between threads never changes a result, only its cost.

use std::collections::{BTreeMap, HashMap};
use std::hash::Hash;
use std::sync::{Arc, Mutex};

/// Usage counters of a cache.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CacheStats {
    pub budget_bytes: u64,
    pub used_bytes: u64,
    pub peak_bytes: u64,
    pub entries: u64,
    pub hits: u64,
    pub misses: u64,
    pub evictions: u64,
}

struct Inner<K, V> {
    map: HashMap<K, (Arc<V>, u64, u64)>,
    order: BTreeMap<u64, K>,
    clock: u64,
    stats: CacheStats,
}

/// LRU cache of `Arc<V>` values; each value's size in bytes is given on insertion.
pub struct LruCache<K, V> {
    inner: Mutex<Inner<K, V>>,
}

impl<K: Eq + Hash + Clone, V> LruCache<K, V> {
    pub fn new(budget_bytes: u64) -> Self {
        LruCache {
            inner: Mutex::new(Inner {
                map: HashMap::new(),
                order: BTreeMap::new(),
                clock: 0,
                stats: CacheStats {
                    budget_bytes,
                    ..CacheStats::default()
                },
            }),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner<K, V>> {
        // A panic while holding the lock cannot leave the map inconsistent with `order` in a way
        // that matters for correctness (values are pure), so recover from poisoning.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The value for `key`, computing it with `make` (outside the lock) on a miss. `make`
    /// returns the value and its size in bytes; values larger than the budget are returned
    /// without being stored.
    pub fn get_or_try_insert<E>(
        &self,
        key: &K,
        make: impl FnOnce() -> Result<(V, u64), E>,
    ) -> Result<Arc<V>, E> {
        {
            let mut g = self.lock();
            let g = &mut *g;
            g.clock += 1;
            let now = g.clock;
            if let Some(e) = g.map.get_mut(key) {
                let old = e.1;
                e.1 = now;
                let v = e.0.clone();
                g.order.remove(&old);
                g.order.insert(now, key.clone());
                g.stats.hits += 1;
                return Ok(v);
            }
            g.stats.misses += 1;
        }
        let (value, bytes) = make()?;
        let value = Arc::new(value);
        let mut g = self.lock();
        let g = &mut *g;
        if bytes > g.stats.budget_bytes {
            return Ok(value);
        }
        if let Some(e) = g.map.get(key) {
            // Another thread inserted the same (identical) value meanwhile.
            return Ok(e.0.clone());
        }
        while g.stats.used_bytes + bytes > g.stats.budget_bytes {
            let Some((&stamp, _)) = g.order.iter().next() else {
                break;
            };
            if let Some(k) = g.order.remove(&stamp) {
                if let Some((_, _, b)) = g.map.remove(&k) {
                    g.stats.used_bytes -= b;
                    g.stats.evictions += 1;
                }
            }
        }
        g.clock += 1;
        let now = g.clock;
        g.order.insert(now, key.clone());
        g.map.insert(key.clone(), (value.clone(), now, bytes));
        g.stats.used_bytes += bytes;
        g.stats.peak_bytes = g.stats.peak_bytes.max(g.stats.used_bytes);
        g.stats.entries = g.map.len() as u64;
        Ok(value)
    }

    pub fn stats(&self) -> CacheStats {
        let g = self.lock();
        CacheStats {
            entries: g.map.len() as u64,
            ..g.stats
        }
    }

    /// (entries, bytes) of the stored values per kind, `kind(key) < kinds` (what fills the
    /// budget); kinds out of range are not counted.
    pub fn usage_by(&self, kinds: usize, kind: impl Fn(&K) -> usize) -> Vec<(u64, u64)> {
        let g = self.lock();
        let mut out = vec![(0u64, 0u64); kinds];
        for (k, (_, _, bytes)) in &g.map {
            if let Some(slot) = out.get_mut(kind(k)) {
                slot.0 += 1;
                slot.1 += bytes;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lru_never_exceeds_budget_and_evicts_oldest() {
        let c: LruCache<u32, Vec<u8>> = LruCache::new(100);
        let put = |k: u32, n: u64| {
            c.get_or_try_insert::<()>(&k, || Ok((vec![0; n as usize], n)))
                .unwrap()
        };
        put(1, 40);
        put(2, 40);
        put(1, 40); // hit: 1 becomes the most recent
        put(3, 40); // evicts 2
        let s = c.stats();
        assert_eq!((s.hits, s.misses, s.evictions, s.entries), (1, 3, 1, 2));
        assert!(s.used_bytes <= 100 && s.peak_bytes <= 100);
        put(2, 40); // miss again: evicts 1
        assert_eq!(c.stats().misses, 4);
        put(3, 40);
        assert_eq!(c.stats().hits, 2);
        // Larger than the budget: returned, not stored.
        assert_eq!(put(9, 1000).len(), 1000);
        assert!(c.stats().used_bytes <= 100);
        // Usage by kind (odd / even keys here: 3 and 2 are stored) sums to the totals.
        let by = c.usage_by(2, |k| (*k % 2) as usize);
        assert_eq!(by, vec![(1, 40), (1, 40)]);
        let s = c.stats();
        assert_eq!(
            (by[0].0 + by[1].0, by[0].1 + by[1].1),
            (s.entries, s.used_bytes)
        );
    }
}
