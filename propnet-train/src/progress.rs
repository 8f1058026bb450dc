//! Progress bars for long host work (hidden when not wanted, e.g. under `--json`).

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle, TermLike};
use std::sync::{Arc, Mutex};

/// A bar of `len` units named `what`; hidden unless `show`.
pub fn bar(len: u64, what: &str, show: bool) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let b = ProgressBar::new(len);
    let style = ProgressStyle::with_template("{spinner} {msg} [{bar:30}] {pos}/{len} ({eta})")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
    b.set_style(style);
    b.set_message(what.to_string());
    b
}

/// Where the bars of long runs draw: stderr when it is a terminal; otherwise (a run in the
/// background, its stderr a log file) each redraw as plain lines, at most one a second, so a
/// log shows how far a run of many minutes per unit has come.
pub fn draw_target() -> ProgressDrawTarget {
    use std::io::IsTerminal;
    if std::io::stderr().is_terminal() {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::term_like_with_hz(
            Box::new(LogLines(Arc::new(Mutex::new(std::io::stderr())))),
            1,
        )
    }
}

/// A `TermLike` that writes each drawn line as a line of its own and ignores cursor moves
/// and clears (a log file has no cursor).
#[derive(Debug, Clone)]
pub struct LogLines<W>(pub Arc<Mutex<W>>);

impl<W: std::io::Write + std::fmt::Debug + Send> TermLike for LogLines<W> {
    fn width(&self) -> u16 {
        100
    }
    fn move_cursor_up(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_down(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_right(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_left(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn write_line(&self, s: &str) -> std::io::Result<()> {
        if s.trim().is_empty() {
            return Ok(());
        }
        let mut w = self
            .0
            .lock()
            .map_err(|_| std::io::Error::other("log poisoned"))?;
        writeln!(w, "{s}")
    }
    fn write_str(&self, s: &str) -> std::io::Result<()> {
        self.write_line(s)
    }
    fn clear_line(&self) -> std::io::Result<()> {
        Ok(())
    }
    fn flush(&self) -> std::io::Result<()> {
        let mut w = self
            .0
            .lock()
            .map_err(|_| std::io::Error::other("log poisoned"))?;
        w.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bar_drawn_to_a_log_writes_its_progress_as_lines() {
        let log = Arc::new(Mutex::new(Vec::<u8>::new()));
        let multi = indicatif::MultiProgress::with_draw_target(ProgressDrawTarget::term_like(
            Box::new(LogLines(log.clone())),
        ));
        let b = multi.add(bar(3, "PropNet", true));
        b.inc(1);
        b.inc(1);
        b.finish();
        let text = String::from_utf8(log.lock().unwrap().clone()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert!(
            lines
                .iter()
                .any(|l| l.contains("PropNet") && l.contains("1/3")),
            "{text}"
        );
        assert!(lines.iter().any(|l| l.contains("3/3")), "{text}");
        // No terminal control sequences in a log.
        assert!(!text.contains('\u{1b}'), "{text:?}");
    }
}
