//! The numbers of replay's snapshot files, little-endian whatever the machine: what the ring
//! ([`crate::buffer`]) and the snapshot around it ([`crate::snapshot`]) write and read.

use std::io::{Read, Write};

pub(crate) fn put_u64(w: &mut impl Write, v: u64) -> std::io::Result<()> {
    w.write_all(&v.to_le_bytes())
}

pub(crate) fn put_f32s(w: &mut impl Write, v: &[f32]) -> std::io::Result<()> {
    if cfg!(target_endian = "little") {
        // The bytes in memory are the little-endian ones: one write of the whole slice.
        w.write_all(bytemuck::cast_slice::<f32, u8>(v))
    } else {
        for x in v {
            w.write_all(&x.to_le_bytes())?;
        }
        Ok(())
    }
}

pub(crate) fn put_u32s(w: &mut impl Write, v: &[u32]) -> std::io::Result<()> {
    for x in v {
        w.write_all(&x.to_le_bytes())?;
    }
    Ok(())
}

pub(crate) fn get_u64(r: &mut impl Read) -> std::io::Result<u64> {
    let mut b = [0; 8];
    r.read_exact(&mut b)?;
    Ok(u64::from_le_bytes(b))
}

pub(crate) fn get_f32s(r: &mut impl Read, v: &mut [f32]) -> std::io::Result<()> {
    r.read_exact(bytemuck::cast_slice_mut::<f32, u8>(v))?;
    if cfg!(target_endian = "big") {
        for x in v.iter_mut() {
            *x = f32::from_bits(u32::from_le(x.to_bits()));
        }
    }
    Ok(())
}

pub(crate) fn get_u32s(r: &mut impl Read, v: &mut [u32]) -> std::io::Result<()> {
    let mut b = [0; 4];
    for x in v.iter_mut() {
        r.read_exact(&mut b)?;
        *x = u32::from_le_bytes(b);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_written_little_endian_and_read_back() {
        let mut bytes = Vec::new();
        put_u64(&mut bytes, 0x0102_0304_0506_0708).unwrap();
        put_f32s(&mut bytes, &[1.0, -2.5]).unwrap();
        put_u32s(&mut bytes, &[0x0a0b_0c0d]).unwrap();
        let mut want = 0x0102_0304_0506_0708u64.to_le_bytes().to_vec();
        want.extend(1.0f32.to_bits().to_le_bytes());
        want.extend((-2.5f32).to_bits().to_le_bytes());
        want.extend(0x0a0b_0c0du32.to_le_bytes());
        assert_eq!(bytes, want);
        let mut r = bytes.as_slice();
        let (mut f, mut u) = ([0.0f32; 2], [0u32; 1]);
        assert_eq!(get_u64(&mut r).unwrap(), 0x0102_0304_0506_0708);
        get_f32s(&mut r, &mut f).unwrap();
        get_u32s(&mut r, &mut u).unwrap();
        assert_eq!((f, u), ([1.0, -2.5], [0x0a0b_0c0d]));
        assert!(r.is_empty());
    }
}
