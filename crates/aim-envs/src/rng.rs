//! numpy's random numbers, reproduced bit for bit.
//!
//! Gymnasium seeds an environment with `np.random.Generator(np.random.PCG64(SeedSequence(seed)))`
//! and MiniGrid draws every random number through `Generator.integers(lo, hi)`. To generate the
//! same layouts as the Python package from the same seed we reproduce, exactly:
//!
//! - [`SeedSequence`]: numpy's entropy mixing (`mix_entropy`, `generate_state`);
//! - [`Pcg64`]: PCG64 XSL-RR 128/64, including numpy's *buffered* 32-bit output (one 64-bit draw
//!   gives its low half now and its high half on the next 32-bit request);
//! - [`Pcg64::integers`]: numpy's bounded integers for int64 (`random_bounded_uint64` with
//!   Lemire's method on 32 bits when the range fits, and on 64 bits otherwise).
//!
//! `rand_pcg::Pcg64` matches the state transition, but not the buffering nor the bounded draws,
//! hence this small module (see `spec/minigrid.md`).

const INIT_A: u32 = 0x43b0_d7e5;
const MULT_A: u32 = 0x931e_8875;
const INIT_B: u32 = 0x8b51_f9dd;
const MULT_B: u32 = 0x58f3_8ded;
const MIX_MULT_L: u32 = 0xca01_f9dd;
const MIX_MULT_R: u32 = 0x4973_f715;
const XSHIFT: u32 = 16;
const POOL_SIZE: usize = 4;

/// numpy's `SeedSequence` for an integer entropy (no spawn key, pool size 4).
#[derive(Debug, Clone)]
pub struct SeedSequence {
    pool: [u32; POOL_SIZE],
}

fn hashmix(value: u32, hash_const: &mut u32) -> u32 {
    let mut v = value ^ *hash_const;
    *hash_const = hash_const.wrapping_mul(MULT_A);
    v = v.wrapping_mul(*hash_const);
    v ^ (v >> XSHIFT)
}

fn mix(x: u32, y: u32) -> u32 {
    let r = MIX_MULT_L.wrapping_mul(x).wrapping_sub(MIX_MULT_R.wrapping_mul(y));
    r ^ (r >> XSHIFT)
}

impl SeedSequence {
    /// The sequence for a non-negative integer seed, as `SeedSequence(seed)`.
    pub fn new(seed: u64) -> Self {
        // The integer as little-endian u32 words; 0 gives [0].
        let mut entropy: Vec<u32> = vec![seed as u32];
        if seed >> 32 != 0 {
            entropy.push((seed >> 32) as u32);
        }
        let mut pool = [0u32; POOL_SIZE];
        let mut hash_const = INIT_A;
        for (i, slot) in pool.iter_mut().enumerate() {
            let word = entropy.get(i).copied().unwrap_or(0);
            *slot = hashmix(word, &mut hash_const);
        }
        for i_src in 0..POOL_SIZE {
            for i_dst in 0..POOL_SIZE {
                if i_src != i_dst {
                    let h = hashmix(pool[i_src], &mut hash_const);
                    pool[i_dst] = mix(pool[i_dst], h);
                }
            }
        }
        for &word in entropy.iter().skip(POOL_SIZE) {
            for slot in pool.iter_mut() {
                let h = hashmix(word, &mut hash_const);
                *slot = mix(*slot, h);
            }
        }
        Self { pool }
    }

    /// `generate_state(n_words, dtype=uint32)`.
    pub fn generate_state_u32(&self, n_words: usize) -> Vec<u32> {
        let mut hash_const = INIT_B;
        (0..n_words)
            .map(|i| {
                let mut v = self.pool[i % POOL_SIZE] ^ hash_const;
                hash_const = hash_const.wrapping_mul(MULT_B);
                v = v.wrapping_mul(hash_const);
                v ^ (v >> XSHIFT)
            })
            .collect()
    }

    /// `generate_state(n_words, dtype=uint64)`: pairs of u32 words, little-endian.
    pub fn generate_state_u64(&self, n_words: usize) -> Vec<u64> {
        self.generate_state_u32(2 * n_words)
            .chunks(2)
            .map(|w| w[0] as u64 | (w[1] as u64) << 32)
            .collect()
    }
}

const PCG_MULT: u128 = 0x2360_ED05_1FC6_5DA4_4385_DF64_9FCC_F645;

/// numpy's `PCG64` bit generator with its 32-bit buffer, and `Generator.integers`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pcg64 {
    state: u128,
    inc: u128,
    has_uint32: bool,
    uinteger: u32,
}

/// The generator state as numpy reports it in `bit_generator.state`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pcg64State {
    pub state: u128,
    pub inc: u128,
    pub has_uint32: bool,
    pub uinteger: u32,
}

impl Pcg64 {
    /// `Generator(PCG64(SeedSequence(seed)))`, as `np.random.default_rng(seed)`.
    pub fn from_seed(seed: u64) -> Self {
        let s = SeedSequence::new(seed).generate_state_u64(4);
        let initstate = (s[0] as u128) << 64 | s[1] as u128;
        let initseq = (s[2] as u128) << 64 | s[3] as u128;
        Self::new(initstate, initseq)
    }

    /// `pcg64_srandom(initstate, initseq)`.
    pub fn new(initstate: u128, initseq: u128) -> Self {
        let mut rng = Self { state: 0, inc: initseq << 1 | 1, has_uint32: false, uinteger: 0 };
        rng.step();
        rng.state = rng.state.wrapping_add(initstate);
        rng.step();
        rng
    }

    pub fn from_state(s: Pcg64State) -> Self {
        Self { state: s.state, inc: s.inc, has_uint32: s.has_uint32, uinteger: s.uinteger }
    }

    pub fn state(&self) -> Pcg64State {
        Pcg64State { state: self.state, inc: self.inc, has_uint32: self.has_uint32, uinteger: self.uinteger }
    }

    #[inline]
    fn step(&mut self) {
        self.state = self.state.wrapping_mul(PCG_MULT).wrapping_add(self.inc);
    }

    /// One 64-bit output (XSL-RR): step first, then output from the new state.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.step();
        let hi = (self.state >> 64) as u64;
        let lo = self.state as u64;
        (hi ^ lo).rotate_right((self.state >> 122) as u32)
    }

    /// numpy's buffered 32-bit output.
    #[inline]
    pub fn next_u32(&mut self) -> u32 {
        if self.has_uint32 {
            self.has_uint32 = false;
            return self.uinteger;
        }
        let next = self.next_u64();
        self.has_uint32 = true;
        self.uinteger = (next >> 32) as u32;
        next as u32
    }

    /// `Generator.integers(lo, hi)` for int64 (`hi` exclusive). Panics if `hi <= lo`, which
    /// numpy rejects with `ValueError: low >= high`; callers never ask for an empty range.
    #[inline]
    pub fn integers(&mut self, lo: i64, hi: i64) -> i64 {
        assert!(hi > lo, "integers: empty range [{lo}, {hi})");
        let rng = (hi - 1 - lo) as u64;
        if rng == 0 {
            return lo; // numpy returns without drawing.
        }
        let off = if rng < 0xFFFF_FFFF {
            self.bounded_lemire_u32(rng as u32) as u64
        } else if rng == u64::MAX {
            self.next_u64()
        } else {
            self.bounded_lemire_u64(rng)
        };
        lo.wrapping_add(off as i64)
    }

    #[inline]
    fn bounded_lemire_u32(&mut self, rng: u32) -> u32 {
        let rng_excl = rng + 1;
        let mut m = self.next_u32() as u64 * rng_excl as u64;
        let mut leftover = m as u32;
        if leftover < rng_excl {
            let threshold = (u32::MAX - rng) % rng_excl;
            while leftover < threshold {
                m = self.next_u32() as u64 * rng_excl as u64;
                leftover = m as u32;
            }
        }
        (m >> 32) as u32
    }

    fn bounded_lemire_u64(&mut self, rng: u64) -> u64 {
        let rng_excl = rng + 1;
        let mut m = self.next_u64() as u128 * rng_excl as u128;
        let mut leftover = m as u64;
        if leftover < rng_excl {
            let threshold = (u64::MAX - rng) % rng_excl;
            while leftover < threshold {
                m = self.next_u64() as u128 * rng_excl as u128;
                leftover = m as u64;
            }
        }
        (m >> 64) as u64
    }
}

/// splitmix64, the generator the fixtures' random policy uses (and a handy seed scrambler).
#[inline]
pub fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    // Reference values from numpy 2.x:
    // np.random.SeedSequence(0).generate_state(4, np.uint32)
    //   -> [2968811710, 3677149159, 745650761, 2884920346]
    #[test]
    fn seed_sequence_matches_numpy() {
        let ss = SeedSequence::new(0);
        assert_eq!(ss.generate_state_u32(4), vec![2968811710, 3677149159, 745650761, 2884920346]);
    }

    // np.random.default_rng(0).integers(0, 10, 5) -> [8, 6, 5, 2, 3]
    #[test]
    fn integers_match_numpy() {
        let mut r = Pcg64::from_seed(0);
        let got: Vec<i64> = (0..5).map(|_| r.integers(0, 10)).collect();
        assert_eq!(got, vec![8, 6, 5, 2, 3]);
    }

    // r = np.random.default_rng(2**40 + 5); three integers(0, 1000), then integers(0, 2**40)
    #[test]
    fn large_seed_and_wide_range_match_numpy() {
        let mut r = Pcg64::from_seed((1 << 40) + 5);
        let got: Vec<i64> = (0..3).map(|_| r.integers(0, 1000)).collect();
        assert_eq!(got, vec![14, 4, 449]);
        assert_eq!(r.integers(0, 1 << 40), 645665582826);
    }

    #[test]
    fn empty_width_range_draws_nothing() {
        let mut a = Pcg64::from_seed(3);
        let b = a.clone();
        assert_eq!(a.integers(5, 6), 5);
        assert_eq!(a, b);
    }
}
