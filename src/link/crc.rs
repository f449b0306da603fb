//! MAVLink's checksum (CRC-16/MCRF4XX, "X.25" in MAVLink's docs: reflected polynomial 0x8408,
//! initial value 0xFFFF, no final xor), eight bytes at a time from tables built at compile time.
//! The same value as `mavlink::calculate_crc`, which goes a byte at a time through a generic
//! CRC type: about 12 instructions a byte there, under 3 here; every frame in and out of both
//! processes is checked or stamped with it (a test compares the two on random data).

const POLY: u16 = 0x8408;

/// `TABLES[k][b]`: the CRC register's change from byte `b` followed by `k` zero bytes.
const TABLES: [[u16; 256]; 8] = tables();

const fn tables() -> [[u16; 256]; 8] {
    let mut t = [[0u16; 256]; 8];
    let mut b = 0;
    while b < 256 {
        let mut c = b as u16;
        let mut bit = 0;
        while bit < 8 {
            c = if c & 1 != 0 { (c >> 1) ^ POLY } else { c >> 1 };
            bit += 1;
        }
        t[0][b] = c;
        b += 1;
    }
    let mut k = 1;
    while k < 8 {
        let mut b = 0;
        while b < 256 {
            let prev = t[k - 1][b];
            t[k][b] = (prev >> 8) ^ t[0][(prev & 0xFF) as usize];
            b += 1;
        }
        k += 1;
    }
    t
}

#[inline]
fn byte(crc: u16, b: u8) -> u16 {
    (crc >> 8) ^ TABLES[0][((crc ^ b as u16) & 0xFF) as usize]
}

/// The checksum of `data` followed by the message's `extra_crc` byte, as
/// `mavlink::calculate_crc(data, extra_crc)`.
pub fn calculate_crc(data: &[u8], extra_crc: u8) -> u16 {
    let mut crc: u16 = 0xFFFF;
    let mut chunks = data.chunks_exact(8);
    for c in &mut chunks {
        let lo = crc ^ u16::from_le_bytes([c[0], c[1]]);
        crc = TABLES[7][(lo & 0xFF) as usize]
            ^ TABLES[6][(lo >> 8) as usize]
            ^ TABLES[5][c[2] as usize]
            ^ TABLES[4][c[3] as usize]
            ^ TABLES[3][c[4] as usize]
            ^ TABLES[2][c[5] as usize]
            ^ TABLES[1][c[6] as usize]
            ^ TABLES[0][c[7] as usize];
    }
    for &b in chunks.remainder() {
        crc = byte(crc, b);
    }
    byte(crc, extra_crc)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn the_same_checksum_as_mavlinks() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut data = vec![0u8; 300];
        for _ in 0..20_000 {
            let n = rng.random_range(0..=300);
            rng.fill(&mut data[..n]);
            let extra: u8 = rng.random();
            assert_eq!(
                calculate_crc(&data[..n], extra),
                mavlink::calculate_crc(&data[..n], extra),
                "{n} bytes"
            );
        }
        // the check value of CRC-16/MCRF4XX ("123456789", no extra byte: its last byte here)
        assert_eq!(mavlink::calculate_crc(b"12345678", b'9'), 0x6F91);
        assert_eq!(calculate_crc(b"12345678", b'9'), 0x6F91);
        assert_eq!(calculate_crc(&[], 0), mavlink::calculate_crc(&[], 0));
    }
}
