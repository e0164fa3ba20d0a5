//! CRC-8/SAE-J1850 over a frame's identifier and payload, as `can-dbc/finforce.dbc` states it:
//! polynomial 0x1D, initial value 0xFF, no reflection, final xor 0xFF (check value of ASCII
//! "123456789" is 0x4B). The bytes covered are `id & 0xFF`, `id >> 8`, then every data byte but
//! the last, which carries the CRC. Table-driven, `const`, no allocation.

const POLY: u8 = 0x1D;

const fn table() -> [u8; 256] {
    let mut t = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u8;
        let mut b = 0;
        while b < 8 {
            c = if c & 0x80 != 0 {
                (c << 1) ^ POLY
            } else {
                c << 1
            };
            b += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
}

static TABLE: [u8; 256] = table();

/// CRC-8/SAE-J1850 of a byte sequence.
pub fn crc8_j1850(bytes: &[u8]) -> u8 {
    finish(bytes.iter().fold(0xFF, |c, &b| update(c, b)))
}

fn update(crc: u8, byte: u8) -> u8 {
    TABLE[usize::from(crc ^ byte)]
}

fn finish(crc: u8) -> u8 {
    crc ^ 0xFF
}

/// The CRC a frame with identifier `id` carries in its last byte, over `payload` without that
/// byte.
pub fn frame_crc(id: u16, payload: &[u8]) -> u8 {
    let c = update(update(0xFF, (id & 0xFF) as u8), (id >> 8) as u8);
    finish(payload.iter().fold(c, |c, &b| update(c, b)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_value_of_the_catalogue() {
        // reveng catalogue, CRC-8/SAE-J1850: check=0x4b
        assert_eq!(crc8_j1850(b"123456789"), 0x4B);
    }

    #[test]
    fn autosar_e2e_examples() {
        // AUTOSAR CRC library spec (SWS_Crc), 8-bit SAE J1850 test vectors
        assert_eq!(crc8_j1850(&[0x00, 0x00, 0x00, 0x00]), 0x59);
        assert_eq!(crc8_j1850(&[0xF2, 0x01, 0x83]), 0x37);
        assert_eq!(crc8_j1850(&[0x0F, 0xAA, 0x00, 0x55]), 0x79);
        assert_eq!(crc8_j1850(&[0xFF, 0xFF, 0xFF, 0xFF]), 0x74);
    }

    #[test]
    fn frame_crc_covers_the_identifier_first() {
        let payload = [1, 2, 3];
        assert_eq!(
            frame_crc(0x101, &payload),
            crc8_j1850(&[0x01, 0x01, 1, 2, 3])
        );
        assert_ne!(frame_crc(0x101, &payload), frame_crc(0x102, &payload));
    }
}
