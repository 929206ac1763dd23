//! CRC-16/BUYPASS, the Protocol 2.0 packet checksum.

/// CRC-16/BUYPASS generator polynomial.
const CRC_POLY: u16 = 0x8005;

const CRC_TABLE: [u16; 256] = build_crc_table();

const fn build_crc_table() -> [u16; 256] {
    let mut table = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = (i as u16) << 8;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 0x8000 != 0 { (crc << 1) ^ CRC_POLY } else { crc << 1 };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
}

/// Continue a CRC-16/BUYPASS over `data`, starting from `crc`.
pub fn crc16_update(crc: u16, data: &[u8]) -> u16 {
    data.iter().fold(crc, |crc, &byte| (crc << 8) ^ crc_table_entry((crc >> 8) as u8 ^ byte))
}

/// A `u8` always indexes the 256-entry table, so this cannot go out of bounds.
fn crc_table_entry(index: u8) -> u16 {
    CRC_TABLE[usize::from(index)]
}

/// The Protocol 2.0 CRC (CRC-16/BUYPASS: poly 0x8005, init 0, not reflected, no xorout).
pub fn crc16(data: &[u8]) -> u16 {
    crc16_update(0, data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_table_matches_bitwise_definition() {
        fn bitwise(data: &[u8]) -> u16 {
            let mut crc = 0u16;
            for &b in data {
                crc ^= u16::from(b) << 8;
                for _ in 0..8 {
                    crc = if crc & 0x8000 != 0 { (crc << 1) ^ CRC_POLY } else { crc << 1 };
                }
            }
            crc
        }
        let data: [u8; 9] = *b"123456789";
        // CRC-16/BUYPASS catalogue check value.
        assert_eq!(crc16(&data), 0xFEE8);
        assert_eq!(bitwise(&data), 0xFEE8);
        for i in 0..=255u8 {
            assert_eq!(crc16(&[i, i ^ 0x5A]), bitwise(&[i, i ^ 0x5A]));
        }
    }
}
