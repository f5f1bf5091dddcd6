//! Serial I/O at the edge: the [`Port`] seam the bus owner drives, a Linux serial port behind it
//! ([`SerialPort`]: raw 8N1 through termios, locked for this process), and the pseudo-terminal an
//! emulated bus serves on ([`Pty`]).

use nix::fcntl::{Flock, FlockArg};
use nix::poll::{PollFd, PollFlags};
use nix::sys::termios::{self, BaudRate, ControlFlags, SetArg, SpecialCharacterIndices};
use nix::sys::time::TimeSpec;
use std::fmt;
use std::fs::File;
use std::io::{self, Read, Write};
use std::os::fd::AsFd;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A byte link to a bus of devices.
pub trait Port: Send + fmt::Debug {
    /// Writes every byte (one write where the link allows).
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()>;
    /// Waits at most `timeout` for input, then reads what is there into `buf`; `Ok(0)` when
    /// nothing came.
    fn read_timeout(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize>;
    /// Drops input not read yet.
    fn discard_input(&mut self) -> io::Result<()>;
}

/// Waits up to `timeout` for `file` to be readable.
fn readable(file: &File, timeout: Duration) -> io::Result<bool> {
    let mut fds = [PollFd::new(file.as_fd(), PollFlags::POLLIN)];
    let ts = TimeSpec::from_duration(timeout);
    loop {
        match nix::poll::ppoll(&mut fds, Some(ts), None) {
            Ok(0) => return Ok(false),
            Ok(_) => {
                let ev = fds[0].revents().unwrap_or(PollFlags::empty());
                if ev.intersects(PollFlags::POLLERR | PollFlags::POLLNVAL) {
                    return Err(io::Error::new(io::ErrorKind::BrokenPipe, "the serial link failed"));
                }
                return Ok(ev.intersects(PollFlags::POLLIN | PollFlags::POLLHUP));
            }
            Err(nix::errno::Errno::EINTR) => continue,
            Err(e) => return Err(e.into()),
        }
    }
}

/// Reads from a non-blocking `file` after waiting for it.
fn read_nonblocking(mut file: &File, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
    if !readable(file, timeout)? {
        return Ok(0);
    }
    match file.read(buf) {
        Ok(n) => Ok(n),
        Err(e) if e.kind() == io::ErrorKind::WouldBlock || e.kind() == io::ErrorKind::Interrupted => Ok(0),
        Err(e) => Err(e),
    }
}

/// Writes all of `bytes` to a non-blocking `file`, waiting while it is full.
fn write_nonblocking(mut file: &File, mut bytes: &[u8]) -> io::Result<()> {
    while !bytes.is_empty() {
        match file.write(bytes) {
            Ok(0) => return Err(io::Error::new(io::ErrorKind::WriteZero, "the serial link took no bytes")),
            Ok(n) => bytes = &bytes[n..],
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                let mut fds = [PollFd::new(file.as_fd(), PollFlags::POLLOUT)];
                let _ = nix::poll::ppoll(&mut fds, Some(TimeSpec::from_duration(Duration::from_millis(10))), None);
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

/// Raw 8N1 at `baud`, no flow control, reads that return at once.
fn make_raw(file: &File, baud: Option<BaudRate>) -> io::Result<()> {
    let mut t = termios::tcgetattr(file)?;
    termios::cfmakeraw(&mut t);
    if let Some(b) = baud {
        termios::cfsetspeed(&mut t, b)?;
    }
    t.control_flags |= ControlFlags::CLOCAL | ControlFlags::CREAD;
    t.control_flags &= !(ControlFlags::CSTOPB | ControlFlags::PARENB | ControlFlags::CRTSCTS);
    t.control_chars[SpecialCharacterIndices::VMIN as usize] = 0;
    t.control_chars[SpecialCharacterIndices::VTIME as usize] = 0;
    termios::tcsetattr(file, SetArg::TCSANOW, &t)?;
    Ok(())
}

/// The baud rates a qbmove speaks: 2,000,000 (its default) and 460,800 (`cmd_set_baudrate`).
pub fn baud_rate(baud: u32) -> Option<BaudRate> {
    match baud {
        2_000_000 => Some(BaudRate::B2000000),
        460_800 => Some(BaudRate::B460800),
        _ => None,
    }
}

/// A serial port owned by this process (an exclusive `flock`, so a second bus owner on the same
/// port is refused).
#[derive(Debug)]
pub struct SerialPort {
    file: Flock<File>,
    path: PathBuf,
    /// What became of the USB adapter's latency timer (see [`SerialPort::open`]).
    pub low_latency: LowLatency,
}

/// The USB serial adapter's latency timer (FTDI's `latency_timer`, 16 ms by default, which
/// would hold every reply that long).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LowLatency {
    /// Set to 1 ms.
    Set,
    /// Already 1 ms.
    Already,
    /// The device has no such setting (not an FTDI adapter, or a pseudo-terminal).
    NotOffered,
    /// There, but it could not be set (the message says why: usually permissions).
    Failed(String),
}

impl SerialPort {
    /// Opens `path` raw at `baud` (2,000,000 or 460,800: see [`crate::spec::QbmoveSpec::open`]
    /// for how a bus is brought to 460,800), locks it, drops stale input, and sets
    /// the USB adapter's latency timer to 1 ms where Linux offers it
    /// (`/sys/class/tty/<name>/device/latency_timer`).
    pub fn open(path: &Path, baud: u32) -> io::Result<Self> {
        let rate = baud_rate(baud).ok_or_else(|| {
            io::Error::new(io::ErrorKind::InvalidInput, format!("baud {baud}: a qbmove speaks 2000000 or 460800"))
        })?;
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags(nix::libc::O_NOCTTY | nix::libc::O_NONBLOCK)
            .open(path)?;
        let file = Flock::lock(file, FlockArg::LockExclusiveNonblock).map_err(|(_, e)| {
            io::Error::new(io::ErrorKind::WouldBlock, format!("{} is in use by another process ({e})", path.display()))
        })?;
        make_raw(&file, Some(rate))?;
        termios::tcflush(&*file, termios::FlushArg::TCIOFLUSH)?;
        let low_latency = set_low_latency(path);
        Ok(Self { file, path: path.to_path_buf(), low_latency })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Switches this end of the link to `baud` (2,000,000 or 460,800).
    pub fn set_baud(&mut self, baud: u32) -> io::Result<()> {
        let rate = baud_rate(baud).ok_or_else(|| {
            io::Error::new(io::ErrorKind::InvalidInput, format!("baud {baud}: a qbmove speaks 2000000 or 460800"))
        })?;
        make_raw(&self.file, Some(rate))
    }
}

fn set_low_latency(path: &Path) -> LowLatency {
    let real = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    let Some(name) = real.file_name() else { return LowLatency::NotOffered };
    let timer = Path::new("/sys/class/tty").join(name).join("device/latency_timer");
    match std::fs::read_to_string(&timer) {
        Err(_) => LowLatency::NotOffered,
        Ok(v) if v.trim() == "1" => LowLatency::Already,
        Ok(_) => match std::fs::write(&timer, "1") {
            Ok(()) => LowLatency::Set,
            Err(e) => LowLatency::Failed(format!("{}: {e}", timer.display())),
        },
    }
}

impl Port for SerialPort {
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        write_nonblocking(&self.file, bytes)
    }
    fn read_timeout(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        read_nonblocking(&self.file, buf, timeout)
    }
    fn discard_input(&mut self) -> io::Result<()> {
        Ok(termios::tcflush(&*self.file, termios::FlushArg::TCIFLUSH)?)
    }
}

/// A pseudo-terminal whose other end a driver opens as its serial port: the emulated bus reads
/// and writes [`Pty::master`]. The slave end stays open here too, so a driver closing and
/// reopening it never makes the master see a hang-up.
#[derive(Debug)]
pub struct Pty {
    master: File,
    _slave: File,
    slave_path: PathBuf,
}

impl Pty {
    /// A new raw pseudo-terminal.
    pub fn open() -> io::Result<Self> {
        let pair = nix::pty::openpty(None, None)?;
        let slave = File::from(pair.slave);
        make_raw(&slave, None)?;
        let slave_path = nix::unistd::ttyname(&slave)?;
        let master = File::from(pair.master);
        nix::fcntl::fcntl(
            std::os::fd::AsRawFd::as_raw_fd(&master),
            nix::fcntl::FcntlArg::F_SETFL(nix::fcntl::OFlag::O_NONBLOCK),
        )?;
        Ok(Self { master, _slave: slave, slave_path })
    }

    /// The path a driver opens (`/dev/pts/N`).
    pub fn slave_path(&self) -> &Path {
        &self.slave_path
    }

    pub fn master(&self) -> &File {
        &self.master
    }

    /// Waits at most `timeout` for bytes from the driver.
    pub fn read_timeout(&self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        match read_nonblocking(&self.master, buf, timeout) {
            // EIO: no driver has the slave open any more (ours is open, so rarely seen).
            Err(e) if e.raw_os_error() == Some(nix::libc::EIO) => Ok(0),
            other => other,
        }
    }

    /// Sends bytes to the driver.
    pub fn write_all(&self, bytes: &[u8]) -> io::Result<()> {
        write_nonblocking(&self.master, bytes)
    }
}
