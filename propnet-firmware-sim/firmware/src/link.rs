//! The host link of the closed loop: lines of text over semihosting file I/O (QEMU's
//! `target=native`, or a debug probe on a board), on two named pipes the host creates in
//! QEMU's working directory: [`TO_FIRMWARE`] and [`FROM_FIRMWARE`]. The host sends a line,
//! the firmware answers one; floats travel as the hex of their bits, so both sides see the
//! same values. (QEMU's semihosting console does not block a read for input from a pipe, so
//! the console is left to the log.)

use cortex_m_semihosting::syscall;

/// Longest line the host sends (a rope reading: 22 rows of 4 floats).
const LINE: usize = 1024;

/// The pipe the host writes.
pub const TO_FIRMWARE: &str = "to-firmware\0";
/// The pipe the firmware writes.
pub const FROM_FIRMWARE: &str = "from-firmware\0";

/// The two pipes.
pub struct Link {
    rd: usize,
    wr: usize,
    buf: [u8; LINE],
}

/// Why a line could not be read.
#[derive(Debug)]
pub enum LinkError {
    /// The console could not be opened.
    Open,
    /// The host closed its end.
    Closed,
    /// A line longer than the buffer.
    TooLong,
    /// A field that does not parse, or is missing.
    Field,
}

impl Link {
    /// Opens the two pipes (the host opens them in the same order: reading first).
    pub fn open() -> Result<Self, LinkError> {
        let open = |name: &str, mode: usize| {
            // SAFETY: SYS_OPEN with a NUL-terminated name, a mode (0 "r", 4 "w"), and the
            // name's length without the NUL.
            let fd = unsafe { syscall!(OPEN, name.as_ptr(), mode, name.len() - 1) };
            if fd == usize::MAX {
                Err(LinkError::Open)
            } else {
                Ok(fd)
            }
        };
        let rd = open(TO_FIRMWARE, 0)?;
        let wr = open(FROM_FIRMWARE, 4)?;
        Ok(Self {
            rd,
            wr,
            buf: [0; LINE],
        })
    }

    /// Sends `args` and a newline.
    pub fn send(&mut self, args: core::fmt::Arguments<'_>) -> Result<(), LinkError> {
        let mut w = LineWriter {
            buf: [0; LINE],
            n: 0,
        };
        core::fmt::write(&mut w, args).map_err(|_| LinkError::TooLong)?;
        core::fmt::Write::write_str(&mut w, "\n").map_err(|_| LinkError::TooLong)?;
        let b = &w.buf[..w.n];
        // SAFETY: SYS_WRITE of `b`; it returns the bytes not written.
        let left = unsafe { syscall!(WRITE, self.wr, b.as_ptr(), b.len()) };
        if left != 0 {
            return Err(LinkError::Closed);
        }
        Ok(())
    }

    /// The next line, without its newline.
    pub fn line(&mut self) -> Result<Tokens<'_>, LinkError> {
        let mut n = 0;
        loop {
            let mut b = [0u8; 1];
            // SAFETY: SYS_READ of one byte into `b`; it returns the bytes not read.
            let left = unsafe { syscall!(READ, self.rd, b.as_mut_ptr(), 1) };
            if left != 0 {
                return Err(LinkError::Closed);
            }
            match b[0] {
                b'\n' => break,
                b'\r' => {}
                c => {
                    let slot = self.buf.get_mut(n).ok_or(LinkError::TooLong)?;
                    *slot = c;
                    n += 1;
                }
            }
        }
        let s = core::str::from_utf8(&self.buf[..n]).map_err(|_| LinkError::Field)?;
        Ok(Tokens(s.split_ascii_whitespace()))
    }
}

/// The fields of a line.
pub struct Tokens<'a>(core::str::SplitAsciiWhitespace<'a>);

impl Tokens<'_> {
    /// The next field as text.
    pub fn word(&mut self) -> Result<&str, LinkError> {
        self.0.next().ok_or(LinkError::Field)
    }

    /// The next field as a decimal integer.
    pub fn int(&mut self) -> Result<usize, LinkError> {
        self.word()?.parse().map_err(|_| LinkError::Field)
    }

    /// The next field as an f32 from the hex of its bits.
    pub fn f32(&mut self) -> Result<f32, LinkError> {
        u32::from_str_radix(self.word()?, 16)
            .map(f32::from_bits)
            .map_err(|_| LinkError::Field)
    }
}

/// Formats a line into a fixed buffer.
struct LineWriter {
    buf: [u8; LINE],
    n: usize,
}

impl core::fmt::Write for LineWriter {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        let end = self.n + s.len();
        let dst = self.buf.get_mut(self.n..end).ok_or(core::fmt::Error)?;
        dst.copy_from_slice(s.as_bytes());
        self.n = end;
        Ok(())
    }
}
