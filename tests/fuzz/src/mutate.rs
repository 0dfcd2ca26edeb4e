//! Mutators: byte-level (bit flips, interesting integers, splices, truncation, duplication)
//! and text-aware ones for TOML (numbers swapped for hostile ones, key-aware line edits).

/// xorshift64*: deterministic from its seed, no dependency.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A generator from `seed` (0 is replaced, xorshift cannot leave it).
    pub fn new(seed: u64) -> Self {
        Self(if seed == 0 {
            0x9E37_79B9_7F4A_7C15
        } else {
            seed
        })
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// Uniform in `0..n` (0 when `n` is 0).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next_u64() % n as u64) as usize
        }
    }

    /// True once in `n`.
    pub fn one_in(&mut self, n: usize) -> bool {
        self.below(n) == 0
    }

    /// A random element of `items` (which must not be empty).
    pub fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len())]
    }
}

/// Integers at the edges of every width, written little- or big-endian by [`interesting_int`].
pub const INTERESTING_INTS: &[u64] = &[
    0,
    1,
    2,
    0x7F,
    0x80,
    0xFF,
    0x100,
    0x7FFF,
    0x8000,
    0xFFFF,
    0x1_0000,
    0x7FFF_FFFF,
    0x8000_0000,
    0xFFFF_FFFF,
    0x1_0000_0000,
    i64::MAX as u64,
    i64::MIN as u64,
    u64::MAX,
    u64::MAX - 7,
    u64::MAX - 8,
    u64::MAX / 2,
    1 << 40,
    (-1i64) as u64,
    (-2i64) as u64,
];

/// Floats that break arithmetic: NaN, infinities, the largest and smallest, signed zero.
pub const INTERESTING_FLOATS: &[f64] = &[
    f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
    f64::MAX,
    f64::MIN,
    1e308,
    -1e308,
    f64::MIN_POSITIVE,
    5e-324,
    -0.0,
    0.0,
    1.0,
    -1.0,
    1e-20,
    1e20,
    0.5,
];

/// Hostile number-like TOML values: out of every type's range, non-finite, in other bases.
pub const INTERESTING_TEXT: &[&str] = &[
    "nan",
    "+nan",
    "-nan",
    "inf",
    "+inf",
    "-inf",
    "1e308",
    "-1e308",
    "1.7976931348623157e308",
    "1e309",
    "-0",
    "-0.0",
    "0",
    "0.0",
    "1",
    "-1",
    "2.7",
    "0.5",
    "5e-324",
    "1e-320",
    "1e-20",
    "18446744073709551615",
    "18446744073709551616",
    "9223372036854775807",
    "9223372036854775808",
    "-9223372036854775808",
    "4294967295",
    "4294967296",
    "65535",
    "65536",
    "256",
    "-129",
    "0x7fffffff",
    "0xffffffffffffffff",
    "0o777",
    "0b1",
    "1_000",
    "1e3",
    "\"\"",
    "\"nan\"",
    "\"1\"",
    "true",
    "false",
    "[]",
    "[nan]",
    "[1, 2]",
    "{}",
    "{ a = 1 }",
    "1979-05-27T07:32:00Z",
    "07:32:00",
    "'''x'''",
    "\"\\u0000\"",
    "\"é\"",
];

/// Overwrites `width` bytes at a random place with an interesting integer (or a random
/// neighbour of one), little- or big-endian.
pub fn interesting_int(rng: &mut Rng, data: &mut [u8]) {
    let width = *rng.pick(&[1usize, 2, 4, 8]);
    if data.len() < width {
        return;
    }
    let at = rng.below(data.len() - width + 1);
    let mut v = *rng.pick(INTERESTING_INTS);
    if rng.one_in(4) {
        v = v.wrapping_add(rng.below(17) as u64).wrapping_sub(8);
    }
    // The low `width` bytes of `v`, little-endian or reversed (big-endian).
    let mut bytes = v.to_le_bytes();
    if rng.one_in(2) {
        bytes[..width].reverse();
    }
    let src = &bytes[..width];
    data[at..at + width].copy_from_slice(src);
}

/// Overwrites 8 bytes (or 4, as f32) at a random place with an interesting float.
pub fn interesting_float(rng: &mut Rng, data: &mut [u8]) {
    let f = *rng.pick(INTERESTING_FLOATS);
    let bytes: Vec<u8> = if rng.one_in(3) {
        (f as f32).to_le_bytes().to_vec()
    } else {
        f.to_le_bytes().to_vec()
    };
    if data.len() < bytes.len() {
        return;
    }
    let at = rng.below(data.len() - bytes.len() + 1);
    data[at..at + bytes.len()].copy_from_slice(&bytes);
}

/// One random byte-level mutation of `data`, keeping it at most `max_len` bytes. `other` is
/// another corpus entry for splicing; `dict` tokens of the input's format.
pub fn byte_level(
    rng: &mut Rng,
    data: &mut Vec<u8>,
    other: &[u8],
    dict: &[Vec<u8>],
    max_len: usize,
) {
    match rng.below(14) {
        0 if !data.is_empty() => {
            let i = rng.below(data.len());
            data[i] ^= 1 << rng.below(8);
        }
        1 if !data.is_empty() => {
            let i = rng.below(data.len());
            data[i] = rng.next_u64() as u8;
        }
        2 => interesting_int(rng, data),
        3 => interesting_float(rng, data),
        4 if !data.is_empty() => {
            // Small arithmetic on one byte (a counter, a length, a code).
            let i = rng.below(data.len());
            let d = rng.below(35) as u8;
            data[i] = if rng.one_in(2) {
                data[i].wrapping_add(d)
            } else {
                data[i].wrapping_sub(d)
            };
        }
        5 if !data.is_empty() => {
            // Erase a range.
            let at = rng.below(data.len());
            let most = if rng.one_in(4) { 4096 } else { 16 };
            let n = 1 + rng.below((data.len() - at).min(most));
            data.drain(at..at + n);
        }
        6 => {
            // Insert random bytes (sometimes a run of one byte).
            let at = rng.below(data.len() + 1);
            let n = 1 + rng.below(16);
            let fill = rng.next_u64() as u8;
            let run = rng.one_in(2);
            let bytes: Vec<u8> = (0..n)
                .map(|_| if run { fill } else { rng.next_u64() as u8 })
                .collect();
            data.splice(at..at, bytes);
        }
        7 if !data.is_empty() => {
            // Duplicate a range (repeated records, keys, frames).
            let from = rng.below(data.len());
            let n = 1 + rng.below((data.len() - from).min(512));
            let chunk = data[from..from + n].to_vec();
            let copies = if rng.one_in(8) { 1 + rng.below(32) } else { 1 };
            let at = rng.below(data.len() + 1);
            for _ in 0..copies {
                data.splice(at..at, chunk.iter().copied());
            }
        }
        8 if !data.is_empty() => {
            // Copy a range over another.
            let from = rng.below(data.len());
            let n = 1 + rng.below((data.len() - from).min(64));
            let to = rng.below(data.len());
            let chunk = data[from..from + n].to_vec();
            for (k, b) in chunk.into_iter().enumerate() {
                if let Some(slot) = data.get_mut(to + k) {
                    *slot = b;
                }
            }
        }
        9 if !other.is_empty() => {
            // Splice: our head, another input's tail.
            let cut = rng.below(data.len() + 1);
            let from = rng.below(other.len());
            data.truncate(cut);
            data.extend_from_slice(&other[from..]);
        }
        10 if !data.is_empty() => {
            let keep = rng.below(data.len());
            data.truncate(keep);
        }
        11 | 12 if !dict.is_empty() => {
            let token = rng.pick(dict).clone();
            let at = rng.below(data.len() + 1);
            if rng.one_in(2) || at + token.len() > data.len() {
                data.splice(at..at, token);
            } else {
                data.splice(at..at + token.len(), token);
            }
        }
        _ => {
            if !data.is_empty() {
                let i = rng.below(data.len());
                data[i] ^= 0x80;
            }
        }
    }
    data.truncate(max_len);
}

/// Keys and section names that appear in TOML texts (`key = …` and `[section]` lines).
pub fn toml_keys(texts: &[&str]) -> Vec<Vec<u8>> {
    let mut keys: Vec<Vec<u8>> = Vec::new();
    for text in texts {
        for line in text.lines() {
            let line = line.trim();
            let token = if line.starts_with('[') {
                line.split(['#']).next().unwrap_or("").trim().to_owned()
            } else if let Some((k, _)) = line.split_once('=') {
                if line.starts_with('#') {
                    continue;
                }
                k.trim().to_owned()
            } else {
                continue;
            };
            if !token.is_empty() && !keys.iter().any(|k| k == token.as_bytes()) {
                keys.push(token.into_bytes());
            }
        }
    }
    keys
}

fn line_spans(data: &[u8]) -> Vec<(usize, usize)> {
    let mut spans = Vec::new();
    let mut start = 0;
    for (i, &b) in data.iter().enumerate() {
        if b == b'\n' {
            spans.push((start, i + 1));
            start = i + 1;
        }
    }
    if start < data.len() {
        spans.push((start, data.len()));
    }
    spans
}

fn is_number_byte(b: u8) -> bool {
    b.is_ascii_digit() || matches!(b, b'.' | b'e' | b'E' | b'-' | b'+' | b'_')
}

/// One TOML-aware mutation: a number replaced by a hostile value, a value replaced, a line
/// deleted, duplicated or moved, a key renamed or added from `keys`, a section header added.
pub fn toml_aware(rng: &mut Rng, data: &mut Vec<u8>, keys: &[Vec<u8>], max_len: usize) {
    let lines = line_spans(data);
    match rng.below(11) {
        9 => {
            // A string value stretched past its limit (4-5 kB of one character, or 10-20 kB).
            let Some(q) = data.iter().position(|&b| b == b'"') else {
                return;
            };
            let n = if rng.one_in(4) {
                10_000 + rng.below(10_000)
            } else {
                4000 + rng.below(1200)
            };
            data.splice(q + 1..q + 1, std::iter::repeat_n(b'x', n));
        }
        10 => {
            // An array stretched to a thousand-odd elements.
            let opens: Vec<usize> = (0..data.len())
                .filter(|&i| {
                    data[i] == b'[' && data[..i].iter().rev().find(|&&b| b != b' ') == Some(&b'=')
                })
                .collect();
            if opens.is_empty() {
                return;
            }
            let at = *rng.pick(&opens) + 1;
            let n = 1000 + rng.below(200);
            let items: [&[u8]; 3] = [b"1, ", b"0.5, ", b"\"x\", "];
            let item = *rng.pick(&items);
            let items: Vec<u8> = item.iter().copied().cycle().take(item.len() * n).collect();
            data.splice(at..at, items);
        }
        0 | 1 => {
            // A number token replaced by an interesting value.
            let starts: Vec<usize> = (0..data.len())
                .filter(|&i| data[i].is_ascii_digit() && (i == 0 || !is_number_byte(data[i - 1])))
                .collect();
            if starts.is_empty() {
                return;
            }
            let mut s = *rng.pick(&starts);
            if s > 0 && matches!(data[s - 1], b'-' | b'+') {
                s -= 1;
            }
            let mut e = s + 1;
            while e < data.len() && is_number_byte(data[e]) {
                e += 1;
            }
            let v = rng.pick(INTERESTING_TEXT).as_bytes().to_vec();
            data.splice(s..e, v);
        }
        2 if !lines.is_empty() => {
            // The value of a `key = value` line replaced (type confusion, out of range).
            let kv: Vec<(usize, usize)> = lines
                .iter()
                .copied()
                .filter(|&(s, e)| data[s..e].contains(&b'=') && data[s] != b'#')
                .collect();
            if kv.is_empty() {
                return;
            }
            let (s, e) = *rng.pick(&kv);
            let eq = s + data[s..e].iter().position(|&b| b == b'=').unwrap_or(0);
            let end = if data[e - 1] == b'\n' { e - 1 } else { e };
            let mut v = b" ".to_vec();
            v.extend_from_slice(rng.pick(INTERESTING_TEXT).as_bytes());
            data.splice(eq + 1..end, v);
        }
        3 if !lines.is_empty() => {
            let (s, e) = *rng.pick(&lines);
            data.drain(s..e);
        }
        4 if !lines.is_empty() => {
            // Duplicate a line (a key set twice, a section opened twice).
            let (s, e) = *rng.pick(&lines);
            let line = data[s..e].to_vec();
            let (at, _) = *rng.pick(&lines);
            data.splice(at..at, line);
        }
        5 if lines.len() >= 2 => {
            // Move a line elsewhere (a key into another section).
            let (s, e) = *rng.pick(&lines);
            let line: Vec<u8> = data.drain(s..e).collect();
            let spans = line_spans(data);
            let at = spans
                .get(rng.below(spans.len() + 1))
                .map_or(data.len(), |l| l.0);
            data.splice(at..at, line);
        }
        6 if !keys.is_empty() => {
            // A known key with a hostile value, somewhere (maybe in the wrong section).
            let key = rng.pick(keys).clone();
            let mut line = key;
            if !line.starts_with(b"[") {
                line.extend_from_slice(b" = ");
                line.extend_from_slice(rng.pick(INTERESTING_TEXT).as_bytes());
            }
            line.push(b'\n');
            let at = lines
                .get(rng.below(lines.len() + 1))
                .map_or(data.len(), |l| l.0);
            data.splice(at..at, line);
        }
        7 if !keys.is_empty() && !lines.is_empty() => {
            // A key renamed to another known one (or to a near miss).
            let kv: Vec<(usize, usize)> = lines
                .iter()
                .copied()
                .filter(|&(s, e)| data[s..e].contains(&b'=') && data[s] != b'#')
                .collect();
            if kv.is_empty() {
                return;
            }
            let (s, e) = *rng.pick(&kv);
            let eq = s + data[s..e].iter().position(|&b| b == b'=').unwrap_or(0);
            let mut key = rng.pick(keys).clone();
            if rng.one_in(3) && !key.is_empty() {
                let i = rng.below(key.len());
                key[i] = key[i].wrapping_add(1);
            }
            key.push(b' ');
            data.splice(s..eq, key);
        }
        _ => {
            // A table header: a known section, an array of tables, a dotted path, an empty one.
            let headers: &[&[u8]] = &[
                b"[link]",
                b"[[segment]]",
                b"[end]",
                b"[sim]",
                b"[]",
                b"[a.b.c]",
                b"[[motor]]",
            ];
            let mut line = if !keys.is_empty() && rng.one_in(2) {
                let k = rng.pick(keys).clone();
                if k.starts_with(b"[") {
                    k
                } else {
                    [b"[".as_slice(), &k, b"]"].concat()
                }
            } else {
                rng.pick(headers).to_vec()
            };
            line.push(b'\n');
            let at = lines
                .get(rng.below(lines.len() + 1))
                .map_or(data.len(), |l| l.0);
            data.splice(at..at, line);
        }
    }
    data.truncate(max_len);
}
