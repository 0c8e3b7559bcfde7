//! numpy's legacy `RandomState` (MT19937) and gym's `hash_seed`, bit-exact.
//!
//! MetaDrive draws every random decision of map generation, spawning and traffic from
//! `np.random.RandomState` instances created by `metadrive.utils.random_utils.get_np_random(seed)`:
//! the seed's decimal string is hashed with SHA-512, the first 8 bytes are read as a
//! little-endian 64-bit integer, that integer is split into 32-bit words (least significant
//! first, as `_int_list_from_bigint` does) and the generator is seeded with
//! `RandomState.seed(list)`, i.e. MT19937 `init_by_array`. [`RandomState::from_metadrive_seed`]
//! reproduces that chain; the sampling methods reproduce numpy's legacy algorithms
//! (`random_sample` with 53-bit doubles, `randint` with masked rejection, `choice` with
//! `cdf.searchsorted(side="right")`, Fisher-Yates `shuffle`, the polar Box-Muller `standard_normal`).

use sha2::{Digest, Sha512};

const N: usize = 624;
const M: usize = 397;
const MATRIX_A: u32 = 0x9908_b0df;
const UPPER_MASK: u32 = 0x8000_0000;
const LOWER_MASK: u32 = 0x7fff_ffff;

/// gym's `hash_seed(seed, max_bytes=8)`: the first 8 bytes of SHA-512 of the seed's decimal
/// representation, read as a little-endian unsigned integer.
pub fn hash_seed(seed: u64) -> u64 {
    let digest = Sha512::digest(seed.to_string().as_bytes());
    let mut bytes = [0u8; 8];
    bytes.copy_from_slice(&digest[..8]);
    u64::from_le_bytes(bytes)
}

/// gym's `_int_list_from_bigint`: 32-bit words, least significant first; `[0]` for zero.
pub fn int_list_from_bigint(value: u64) -> Vec<u32> {
    if value == 0 {
        return vec![0];
    }
    let mut out = Vec::with_capacity(2);
    let mut v = value;
    while v > 0 {
        out.push((v & 0xffff_ffff) as u32);
        v >>= 32;
    }
    out
}

/// A Mersenne Twister with numpy's legacy `RandomState` sampling methods.
#[derive(Clone)]
pub struct RandomState {
    mt: [u32; N],
    pos: usize,
    /// Cached second value of the polar Box-Muller method (legacy `gauss`).
    gauss: Option<f64>,
}

impl std::fmt::Debug for RandomState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RandomState")
            .field("pos", &self.pos)
            .finish_non_exhaustive()
    }
}

impl RandomState {
    /// `np.random.RandomState(seed)` for an integer seed in `[0, 2^32)` (MT19937 `init_genrand`).
    pub fn new(seed: u32) -> Self {
        let mut mt = [0u32; N];
        mt[0] = seed;
        for i in 1..N {
            mt[i] = 1_812_433_253u32
                .wrapping_mul(mt[i - 1] ^ (mt[i - 1] >> 30))
                .wrapping_add(i as u32);
        }
        RandomState {
            mt,
            pos: N,
            gauss: None,
        }
    }

    /// `RandomState().seed(key)` for a list of 32-bit words (MT19937 `init_by_array`).
    pub fn from_key(key: &[u32]) -> Self {
        let mut rs = RandomState::new(19_650_218);
        let mt = &mut rs.mt;
        let len = key.len().max(1);
        let mut i = 1usize;
        let mut j = 0usize;
        let mut k = N.max(len);
        while k > 0 {
            let kj = key.get(j).copied().unwrap_or(0);
            mt[i] = (mt[i] ^ (mt[i - 1] ^ (mt[i - 1] >> 30)).wrapping_mul(1_664_525))
                .wrapping_add(kj)
                .wrapping_add(j as u32);
            i += 1;
            j += 1;
            if i >= N {
                mt[0] = mt[N - 1];
                i = 1;
            }
            if j >= len {
                j = 0;
            }
            k -= 1;
        }
        k = N - 1;
        while k > 0 {
            mt[i] = (mt[i] ^ (mt[i - 1] ^ (mt[i - 1] >> 30)).wrapping_mul(1_566_083_941))
                .wrapping_sub(i as u32);
            i += 1;
            if i >= N {
                mt[0] = mt[N - 1];
                i = 1;
            }
            k -= 1;
        }
        mt[0] = 0x8000_0000;
        rs.pos = N;
        rs
    }

    /// MetaDrive's `get_np_random(seed)` for a non-negative integer seed: `hash_seed`, then
    /// `RandomState.seed(_int_list_from_bigint(...))`.
    pub fn from_metadrive_seed(seed: u64) -> Self {
        RandomState::from_key(&int_list_from_bigint(hash_seed(seed)))
    }

    fn generate(&mut self) {
        let mt = &mut self.mt;
        for kk in 0..N {
            let y = (mt[kk] & UPPER_MASK) | (mt[(kk + 1) % N] & LOWER_MASK);
            let mag = if y & 1 == 1 { MATRIX_A } else { 0 };
            mt[kk] = mt[(kk + M) % N] ^ (y >> 1) ^ mag;
        }
        self.pos = 0;
    }

    /// The next raw 32-bit output (tempered).
    pub fn next_u32(&mut self) -> u32 {
        if self.pos >= N {
            self.generate();
        }
        let mut y = self.mt[self.pos];
        self.pos += 1;
        y ^= y >> 11;
        y ^= (y << 7) & 0x9d2c_5680;
        y ^= (y << 15) & 0xefc6_0000;
        y ^= y >> 18;
        y
    }

    /// numpy's `next_uint64` for MT19937: high word first.
    pub fn next_u64(&mut self) -> u64 {
        let hi = self.next_u32() as u64;
        let lo = self.next_u32() as u64;
        (hi << 32) | lo
    }

    /// `random_sample()` / `rand()` / `random()`: a double in `[0, 1)` from 53 random bits.
    pub fn random_sample(&mut self) -> f64 {
        let a = (self.next_u32() >> 5) as f64;
        let b = (self.next_u32() >> 6) as f64;
        (a * 67_108_864.0 + b) / 9_007_199_254_740_992.0
    }

    /// `uniform(low, high)`: `low + (high - low) * random_sample()`.
    pub fn uniform(&mut self, low: f64, high: f64) -> f64 {
        let range = high - low;
        low + range * self.random_sample()
    }

    /// A bounded integer in `[0, rng]` by masked rejection (numpy's `random_bounded_uint64`
    /// with `use_masked=True`). Consumes nothing when `rng == 0`.
    fn bounded(&mut self, rng: u64) -> u64 {
        if rng == 0 {
            return 0;
        }
        if rng <= 0xffff_ffff {
            if rng == 0xffff_ffff {
                return self.next_u32() as u64;
            }
            let mask = mask_for(rng) as u32;
            loop {
                let v = self.next_u32() & mask;
                if v as u64 <= rng {
                    return v as u64;
                }
            }
        }
        if rng == u64::MAX {
            return self.next_u64();
        }
        let mask = mask_for(rng);
        loop {
            let v = self.next_u64() & mask;
            if v <= rng {
                return v;
            }
        }
    }

    /// `randint(low, high)`: an integer in `[low, high)` (legacy masked rejection). Returns `low`
    /// when `high <= low + 1` (numpy raises for `high <= low`; callers never ask for that).
    pub fn randint(&mut self, low: i64, high: i64) -> i64 {
        if high <= low {
            return low;
        }
        let rng = (high - 1).wrapping_sub(low) as u64;
        low.wrapping_add(self.bounded(rng) as i64)
    }

    /// `choice(n)` / `choice(list_of_n)` without probabilities: `randint(0, n)`.
    pub fn choice_index(&mut self, n: usize) -> usize {
        self.randint(0, n as i64) as usize
    }

    /// `choice(n, p=p)`: cumulative sum, normalised by its last entry, searched (side right)
    /// with one `random_sample()`.
    pub fn choice_weighted(&mut self, p: &[f64]) -> usize {
        let mut cdf = Vec::with_capacity(p.len());
        let mut acc = 0.0;
        for &x in p {
            acc += x;
            cdf.push(acc);
        }
        let last = cdf.last().copied().unwrap_or(1.0);
        for c in cdf.iter_mut() {
            *c /= last;
        }
        let u = self.random_sample();
        cdf.iter()
            .position(|&c| c > u)
            .unwrap_or(p.len().saturating_sub(1))
    }

    /// `random_interval(max)`: an integer in `[0, max]` by masked rejection (used by `shuffle`).
    pub fn random_interval(&mut self, max: u64) -> u64 {
        if max == 0 {
            return 0;
        }
        let mask = mask_for(max);
        if max <= 0xffff_ffff {
            loop {
                let v = (self.next_u32() as u64) & mask;
                if v <= max {
                    return v;
                }
            }
        }
        loop {
            let v = self.next_u64() & mask;
            if v <= max {
                return v;
            }
        }
    }

    /// `shuffle(x)` for a 1-D sequence: Fisher-Yates from the end.
    pub fn shuffle<T>(&mut self, x: &mut [T]) {
        let n = x.len();
        if n < 2 {
            return;
        }
        for i in (1..n).rev() {
            let j = self.random_interval(i as u64) as usize;
            x.swap(i, j);
        }
    }

    /// `standard_normal()` (legacy polar Box-Muller with one cached value).
    pub fn standard_normal(&mut self) -> f64 {
        if let Some(g) = self.gauss.take() {
            return g;
        }
        loop {
            let x1 = 2.0 * self.random_sample() - 1.0;
            let x2 = 2.0 * self.random_sample() - 1.0;
            let r2 = x1 * x1 + x2 * x2;
            if r2 < 1.0 && r2 != 0.0 {
                let f = (-2.0 * r2.ln() / r2).sqrt();
                self.gauss = Some(f * x1);
                return f * x2;
            }
        }
    }

    /// `normal(loc, scale)`.
    pub fn normal(&mut self, loc: f64, scale: f64) -> f64 {
        loc + scale * self.standard_normal()
    }
}

/// The smallest all-ones bit mask covering `v`.
fn mask_for(v: u64) -> u64 {
    let mut m = v;
    m |= m >> 1;
    m |= m >> 2;
    m |= m >> 4;
    m |= m >> 8;
    m |= m >> 16;
    m |= m >> 32;
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    // Reference values computed with numpy 1.x/2.x legacy RandomState (see tests/metadrive_maps.rs
    // for more).
    #[test]
    fn init_genrand_matches_numpy() {
        // np.random.RandomState(0).randint(0, 2**32, dtype=np.uint32)[:3] via tomaxint-free path:
        // the raw MT19937 outputs for seed 5489 are the reference sequence of the algorithm.
        let mut r = RandomState::new(5489);
        assert_eq!(r.next_u32(), 3_499_211_612);
        assert_eq!(r.next_u32(), 581_869_302);
        assert_eq!(r.next_u32(), 3_890_346_734);
    }

    #[test]
    fn mask() {
        assert_eq!(mask_for(9999), 16383);
        assert_eq!(mask_for(1), 1);
        assert_eq!(mask_for(2), 3);
    }

    #[test]
    fn bigint_split() {
        assert_eq!(int_list_from_bigint(0), vec![0]);
        assert_eq!(int_list_from_bigint(5), vec![5]);
        assert_eq!(int_list_from_bigint((7u64 << 32) | 3), vec![3, 7]);
    }
}
