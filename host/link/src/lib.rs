//! # groundenc-link: the host end of the sensor-sync board's link
//!
//! [`BoardReader`] turns the bytes of any async reader (a serial port from [`open_serial`], a
//! pseudo-terminal, a socket, a file of logged bytes) into [`LinkEvent`]s: each message with
//! what its sequence number says about its stream, or a damaged frame. It refuses a board
//! whose `Hello` speaks another dialect. Its decoding is [`LinkDecoder`], synchronous and
//! free of I/O, so a recorded link ([`FrameLog`]) needs no runtime. [`CommandWriter`] frames
//! host commands, and [`clock`] maps board ticks to host time from the `TimeSync` replies.

pub mod clock;
mod decoder;
mod session;

pub use decoder::LinkDecoder;
pub use session::{BoardSession, SessionError, StreamEnd, Streamed};

use groundenc_protocol::{
    encode_frame, BoardMessage, Configure, Envelope, FrameError, HostMessage, Incompatible,
    SequenceEvent, SequenceTracker, MAX_FRAME_LEN,
};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};

/// Why the link stopped.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// Reading or writing the port failed.
    #[error("link I/O failed")]
    Io(#[from] std::io::Error),
    /// Opening the serial port failed.
    #[error("cannot open serial port {path} at {baud} baud")]
    Open {
        /// The port.
        path: String,
        /// The requested baud rate.
        baud: u32,
        /// What the OS said.
        #[source]
        source: tokio_serial::Error,
    },
    /// The board speaks another dialect.
    #[error("board refused")]
    Incompatible(#[from] Incompatible),
    /// A recording's `Configure` file does not hold a `Configure`.
    #[error("{path} does not hold the Configure of its recording")]
    RecordedConfigure {
        /// The file.
        path: String,
        /// What was wrong with it.
        #[source]
        source: serde_json::Error,
    },
}

/// Opens the board's link, and opens it again after a disconnect (a USB adapter unplugged
/// and plugged back in).
pub trait Connector {
    /// What the board sends.
    type Reader: AsyncRead + Unpin;
    /// What the host sends.
    type Writer: AsyncWrite + Unpin;
    /// The link, opened; `Ok(None)` where it can never be opened again (a link handed over
    /// once), an error where it cannot be now (the port is not back yet).
    fn connect(&mut self) -> impl std::future::Future<Output = Opened<Self>>;
}

/// What [`Connector::connect`] gives: the link's two halves, if it can be opened ever again.
pub type Opened<C> =
    Result<Option<(<C as Connector>::Reader, <C as Connector>::Writer)>, LinkError>;

/// A serial port by its path: opened again by the same path after a disconnect.
#[derive(Debug, Clone)]
pub struct SerialConnector {
    /// The port, e.g. `/dev/ttyACM0`.
    pub path: String,
    /// Its baud rate.
    pub baud: u32,
}

impl Connector for SerialConnector {
    type Reader = tokio::io::ReadHalf<tokio_serial::SerialStream>;
    type Writer = tokio::io::WriteHalf<tokio_serial::SerialStream>;
    async fn connect(&mut self) -> Opened<Self> {
        Ok(Some(tokio::io::split(open_serial(&self.path, self.baud)?)))
    }
}

/// A link the caller opened, given once: there is nothing to open again after it ends.
pub struct OpenedOnce<R, W>(Option<(R, W)>);

impl<R, W> OpenedOnce<R, W> {
    /// The link's two halves.
    pub fn new(reader: R, writer: W) -> Self {
        Self(Some((reader, writer)))
    }
}

impl<R: AsyncRead + Unpin, W: AsyncWrite + Unpin> Connector for OpenedOnce<R, W> {
    type Reader = R;
    type Writer = W;
    async fn connect(&mut self) -> Opened<Self> {
        Ok(self.0.take())
    }
}

/// Opens a serial port in raw 8N1 mode.
pub fn open_serial(path: &str, baud: u32) -> Result<tokio_serial::SerialStream, LinkError> {
    let builder = tokio_serial::new(path, baud);
    tokio_serial::SerialStream::open(&builder).map_err(|source| LinkError::Open {
        path: path.to_owned(),
        baud,
        source,
    })
}

/// Something that arrived on the link.
// Unboxed: at a few hundred events a second, moving a trace costs less than allocating it.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum LinkEvent {
    /// A message, with what its sequence number says about its stream.
    Message(Envelope<BoardMessage>, SequenceEvent),
    /// A frame was damaged; its messages are lost (later gaps count them per stream).
    Damaged(FrameError),
}

/// Totals for the bytes and frames seen by a [`BoardReader`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameCounts {
    /// Bytes read.
    pub bytes: u64,
    /// Frames that passed their CRC.
    pub frames: u64,
    /// Frames that failed their CRC.
    pub crc_mismatches: u64,
    /// Frames cut short.
    pub truncated: u64,
    /// Runs of bytes too long to be a frame.
    pub oversize: u64,
    /// Frames whose messages did not decode.
    pub decode_errors: u64,
}

/// Reads board messages from an async byte stream (a serial port, a pseudo-terminal, a
/// socket). [`BoardReader::next`] is cancel-safe: its only await is the port's `read`, and
/// everything decoded is kept in the reader, so a `select!` that drops it loses nothing.
pub struct BoardReader<R> {
    port: R,
    chunk: Vec<u8>,
    decoder: LinkDecoder,
    recording: Option<Box<dyn std::io::Write + Send>>,
}

impl<R: AsyncRead + Unpin> BoardReader<R> {
    /// A reader over `port`.
    pub fn new(port: R) -> Self {
        Self {
            port,
            chunk: vec![0; 4096],
            decoder: LinkDecoder::new(),
            recording: None,
        }
    }

    /// Also writes every byte read from now on to `sink`: a frame log, which
    /// [`FrameLog::read`] reads back.
    pub fn record_to(&mut self, sink: Box<dyn std::io::Write + Send>) {
        self.recording = Some(sink);
    }

    /// The next event, or `None` at the end of the stream. An incompatible `Hello` is an
    /// error; everything read before it was already returned.
    pub async fn next(&mut self) -> Result<Option<LinkEvent>, LinkError> {
        loop {
            if let Some(event) = self.decoder.next_event() {
                return Ok(Some(event?));
            }
            let n = self.port.read(&mut self.chunk).await?;
            if n == 0 {
                if let Some(sink) = &mut self.recording {
                    sink.flush()?;
                }
                return Ok(None);
            }
            if let Some(sink) = &mut self.recording {
                sink.write_all(&self.chunk[..n])?;
            }
            self.decoder.feed(&self.chunk[..n]);
        }
    }

    /// Reads from `port` from now on, a reconnected link: the decoding goes on (a frame
    /// cut by the disconnect is counted damaged, and the streams' gaps count what was lost).
    pub fn reconnect(&mut self, port: R) {
        self.port = port;
    }

    /// Losses and arrivals per stream.
    pub fn sequences(&self) -> &SequenceTracker {
        self.decoder.sequences()
    }

    /// The wire length of the frame the last event came in ([`LinkDecoder::last_frame_len`]).
    pub fn last_frame_len(&self) -> usize {
        self.decoder.last_frame_len()
    }

    /// Bytes and frames seen.
    pub fn frame_counts(&self) -> FrameCounts {
        self.decoder.frame_counts()
    }
}

/// Sends host commands, numbering them.
pub struct CommandWriter<W> {
    port: W,
    next_seq: u32,
    wire: Vec<u8>,
}

impl<W: AsyncWrite + Unpin> CommandWriter<W> {
    /// A writer over `port`, numbering commands from 0.
    pub fn new(port: W) -> Self {
        Self {
            port,
            next_seq: 0,
            wire: vec![0; MAX_FRAME_LEN],
        }
    }

    /// Writes to `port` from now on, a reconnected link; commands are numbered on.
    pub fn reconnect(&mut self, port: W) {
        self.port = port;
    }

    /// Frames and sends one command; returns the sequence number the board's reply will name.
    pub async fn send(&mut self, message: HostMessage) -> Result<u32, LinkError> {
        let seq = self.next_seq;
        let envelope = Envelope { seq, message };
        let n = encode_frame(&envelope, &mut self.wire)
            .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))?;
        self.port.write_all(&self.wire[..n]).await?;
        self.port.flush().await?;
        self.next_seq = self.next_seq.wrapping_add(1);
        Ok(seq)
    }
}

/// A recorded link: the bytes a board sent, as a file.
#[derive(Debug, Clone, Default)]
pub struct FrameLog {
    /// The messages, in order.
    pub messages: Vec<Envelope<BoardMessage>>,
    /// Damaged frames, each with its byte offset in the file.
    pub damaged: Vec<FrameError>,
    /// Losses and arrivals per stream.
    pub sequences: SequenceTracker,
    /// Bytes and frames seen.
    pub counts: FrameCounts,
    /// The `Configure` the host sent the board, where the recording kept it (see
    /// [`FrameLog::configure_path`]): it says how encoder counts become metres.
    pub configure: Option<Configure>,
}

impl FrameLog {
    /// Reads a frame log (the raw bytes of a board link, as `groundenc record` and
    /// `groundenc loopback --record` write them), and the `Configure` beside it if there is
    /// one. Damaged frames are listed and skipped; a board of another dialect is an error.
    pub fn read(path: &std::path::Path) -> Result<Self, LinkError> {
        let mut log = Self::decode(&std::fs::read(path)?)?;
        let configure_path = Self::configure_path(path);
        if configure_path.exists() {
            let text = std::fs::read_to_string(&configure_path)?;
            let configure =
                serde_json::from_str(&text).map_err(|source| LinkError::RecordedConfigure {
                    path: configure_path.display().to_string(),
                    source,
                })?;
            log.configure = Some(configure);
        }
        Ok(log)
    }

    /// Where a recording keeps the `Configure` the host sent (`RUN.frames` →
    /// `RUN.configure.json`): the frames carry only what the board sent.
    pub fn configure_path(frames: &std::path::Path) -> std::path::PathBuf {
        frames.with_extension("configure.json")
    }

    /// Writes the `Configure` of the recording at `frames` beside it.
    pub fn write_configure(
        frames: &std::path::Path,
        configure: &Configure,
    ) -> Result<(), LinkError> {
        // Cannot fail: a Configure is plain data.
        let text = serde_json::to_string_pretty(configure).unwrap_or_default();
        std::fs::write(Self::configure_path(frames), text)?;
        Ok(())
    }

    /// Decodes the bytes of a recorded link.
    pub fn decode(bytes: &[u8]) -> Result<Self, LinkError> {
        let mut decoder = LinkDecoder::new();
        decoder.feed(bytes);
        let mut log = FrameLog::default();
        while let Some(event) = decoder.next_event() {
            match event? {
                LinkEvent::Message(m, _) => log.messages.push(m),
                LinkEvent::Damaged(e) => log.damaged.push(e),
            }
        }
        log.sequences = decoder.sequences().clone();
        log.counts = decoder.frame_counts();
        Ok(log)
    }
}
