//! Live localization from a board link: the board is stopped, configured and started, its
//! frames are localized as they arrive (the same [`Localizer`] and [`BoardDecoder`] as a
//! frame log's), its clock is followed by pings, and it is stopped again at the end.
//!
//! The localizer runs on the task that reads the link: a keyframe's update (a few ms, tens
//! at a loop closure) holds the reading back by that long, which the port's buffers absorb
//! at the rig's 34 kB/s; [`Status`] reports the latency.

use std::future::Future;
use std::time::{Duration, Instant};

use groundenc_dataset::RadarSettings;
use groundenc_link::clock::{BoardClock, ClockEstimate, Exchange};
use groundenc_link::{
    BoardReader, BoardSession, CommandWriter, Connector, FrameCounts, LinkError, LinkEvent,
    SessionError,
};
use groundenc_protocol::{BoardMessage, Configure, HostMessage, Ping, SequenceTracker, Stream};
use tokio::io::{AsyncRead, AsyncWrite};

use crate::ate::StampedPose;
use crate::foxglove::{McapLog, McapLogError};
use crate::localizer::{Event, Localizer, LocalizerConfig, Method, Run};
use crate::measurement::{BoardDecoder, BoardUnits, Measurement, UnitsError};

/// How to run live.
#[derive(Debug, Clone)]
pub struct LiveConfig {
    /// What the board is asked to do; its encoder and wheel also turn counts into metres.
    pub configure: Configure,
    /// The localizer's settings.
    pub localizer: LocalizerConfig,
    /// The radar on the board.
    pub radar: RadarSettings,
    /// How long the board may take to answer a command (and to say `Hello` after `Start`).
    pub answer_timeout: Duration,
    /// Time between pings for the board's clock.
    pub ping_interval: Duration,
    /// Time between status reports.
    pub status_interval: Duration,
    /// How long a link that went down is tried again before the run ends.
    pub reconnect_within: Duration,
    /// A board silent this long on an open link (its `Start` lost, its firmware stuck) is
    /// started again; checked at each status report.
    pub restart_silent_after: Duration,
    /// Where to write the run as MCAP as it goes, if anywhere ([`crate::foxglove`]).
    pub mcap: Option<std::path::PathBuf>,
}

impl Default for LiveConfig {
    fn default() -> Self {
        Self {
            configure: Configure::default(),
            localizer: LocalizerConfig::default(),
            radar: RadarSettings::NOGGIN_500,
            answer_timeout: Duration::from_secs(3),
            ping_interval: Duration::from_millis(100),
            status_interval: Duration::from_secs(1),
            reconnect_within: Duration::from_secs(10),
            restart_silent_after: Duration::from_secs(3),
            mcap: None,
        }
    }
}

/// Why live localization could not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The board could not be stopped, configured or started.
    #[error(transparent)]
    Session(#[from] SessionError),
    /// The configuration gives no units.
    #[error(transparent)]
    Units(#[from] UnitsError),
    /// The link could not be opened.
    #[error("cannot open the board's link")]
    Link(#[from] LinkError),
    /// The connector had no link to give.
    #[error("the board's link was already used")]
    NoLink,
    /// The MCAP file could not be created.
    #[error(transparent)]
    Mcap(#[from] McapLogError),
}

/// Where a live run stands.
#[derive(Debug, Clone, Default)]
pub struct Status {
    /// Since the board started, host s.
    pub elapsed_s: f64,
    /// Keyframes estimated.
    pub keyframes: usize,
    /// Loop closures in the graph.
    pub closures: usize,
    /// Messages received.
    pub messages: u64,
    /// Messages lost, by the streams' sequence gaps.
    pub lost: u64,
    /// Frames that failed their CRC or did not decode.
    pub damaged_frames: u64,
    /// Times the board said `Hello` mid-stream (it rebooted) and was started again.
    pub board_restarts: u64,
    /// Times the board fell silent on an open link and was started again.
    pub silent_restarts: u64,
    /// Times the link went down and was opened again.
    pub reconnects: u64,
    /// The longest a measurement took to localize since the last report, ms.
    pub latency_ms_max: f64,
    /// Since the last measurement (or the start), s: a board gone silent shows here, even
    /// one that still answers pings.
    pub silent_s: f64,
    /// The latest keyframe's pose, as estimated when it was made.
    pub latest_pose: Option<StampedPose>,
    /// The board's clock against the host's.
    pub clock: Option<ClockEstimate>,
}

/// Why streaming ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ended {
    /// The caller's stop signal (Ctrl-C, a duration).
    Stopped,
    /// The link reached its end (the board or the port went away).
    LinkClosed,
    /// The link failed mid-stream (an I/O error, a board of another dialect); what came
    /// before is localized and kept.
    LinkLost(String),
}

/// A finished live run.
#[derive(Debug, Clone)]
pub struct LiveRun {
    /// The smoothed trajectory and what the localizer counted.
    pub run: Run,
    /// The last status.
    pub status: Status,
    /// The board's clock.
    pub clock: BoardClock,
    /// Arrivals and losses per stream.
    pub sequences: SequenceTracker,
    /// Bytes and frames.
    pub frames: FrameCounts,
    /// Why it ended.
    pub ended: Ended,
}

/// Localizes live from a board on the link `connector` opens until `stop` resolves or the
/// link ends (and does not come back within `reconnect_within`); `on_status` is told where
/// it stands every `status_interval`.
pub async fn localize_live<C: Connector>(
    mut connector: C,
    method: Method<'_>,
    config: &LiveConfig,
    stop: impl Future<Output = ()>,
    mut on_status: impl FnMut(&Status),
) -> Result<LiveRun, LiveError> {
    let units = BoardUnits::new(&config.configure, 1e6)?;
    let (port_in, port_out) = connector.connect().await?.ok_or(LiveError::NoLink)?;
    let mut link = BoardSession::new(
        BoardReader::new(port_in),
        CommandWriter::new(port_out),
        config.answer_timeout,
    );
    let mut live = Live::new(method, config, units);
    link.start(&config.configure, |m| live.take(m, 0)).await?;
    // Once the board has started: a run that never did leaves no file.
    live.mcap = config.mcap.as_deref().map(McapLog::create).transpose()?;
    tokio::pin!(stop);
    let ended = loop {
        match live
            .stream(&mut link, config, stop.as_mut(), &mut on_status)
            .await
        {
            Streaming::Ended(ended) => break ended,
            // A rebooted board's stream goes on as one (the decoder's business); a board
            // that cannot be started again ends the run, with what came before kept.
            Streaming::BoardRestarted => {
                live.status.board_restarts += 1;
                if let Err(e) = link.restart(|m| live.take(m, 0)).await {
                    break lost(e);
                }
            }
            // A silent board is started again; one that does not answer ends the run with
            // a clear error, instead of a run that waits forever.
            Streaming::Silent => {
                tracing::warn!(
                    "the board has been silent for {:.1} s: starting it again",
                    live.status.silent_s
                );
                live.status.silent_restarts += 1;
                live.last_measurement = Instant::now();
                if let Err(e) = link.start(&config.configure, |m| live.take(m, 0)).await {
                    break lost(e);
                }
            }
            // The port went away: it is opened again, and the stream goes on where it is
            // (what the board sent meanwhile is lost, and counted by its sequence gaps).
            Streaming::LinkDown(ended) => {
                let within = config.reconnect_within;
                match reconnect(&mut connector, within, stop.as_mut()).await {
                    Reconnect::Opened(port_in, port_out) => {
                        tracing::info!("the board's link is back");
                        live.status.reconnects += 1;
                        link.reader.reconnect(port_in);
                        link.writer.reconnect(port_out);
                    }
                    Reconnect::Stopped => break Ended::Stopped,
                    Reconnect::GaveUp => break ended,
                }
            }
        }
    };
    // Stopping is best effort: the port may be gone; what arrives meanwhile is localized.
    if ended == Ended::Stopped {
        let _ = link
            .command(HostMessage::Stop, "Stop", |m| live.take(m, 0))
            .await;
    }
    Ok(live.finish(&link, ended))
}

/// Why [`Live::stream`] returned.
enum Streaming {
    /// The run is over.
    Ended(Ended),
    /// The board said `Hello` mid-stream: it restarted, and waits to be started again.
    BoardRestarted,
    /// The board has sent nothing for `restart_silent_after`.
    Silent,
    /// The port closed or failed: it may come back; if not, the run ends so.
    LinkDown(Ended),
}

/// What trying to open the link again gave.
enum Reconnect<C: Connector> {
    /// It is back.
    Opened(C::Reader, C::Writer),
    /// The caller stopped the run meanwhile.
    Stopped,
    /// It did not come back in time (or cannot be opened again at all).
    GaveUp,
}

/// Opens the link again, every quarter second, for at most `within`.
async fn reconnect<C: Connector>(
    connector: &mut C,
    within: Duration,
    mut stop: std::pin::Pin<&mut impl Future<Output = ()>>,
) -> Reconnect<C> {
    tracing::warn!(
        "the board's link is down: opening it again for {:.0} s",
        within.as_secs_f64()
    );
    let deadline = tokio::time::Instant::now() + within;
    loop {
        tokio::select! {
            biased;
            _ = &mut stop => return Reconnect::Stopped,
            opened = connector.connect() => match opened {
                Ok(Some((port_in, port_out))) => return Reconnect::Opened(port_in, port_out),
                Ok(None) => return Reconnect::GaveUp,
                Err(e) => tracing::debug!("the link is not back yet: {e}"),
            },
        }
        if tokio::time::Instant::now() >= deadline {
            return Reconnect::GaveUp;
        }
        tokio::select! {
            biased;
            _ = &mut stop => return Reconnect::Stopped,
            _ = tokio::time::sleep(Duration::from_millis(250)) => {}
        }
    }
}

/// The link's end by `error`: I/O may come back, anything else ends the run.
fn link_failed(error: LinkError) -> Streaming {
    match error {
        LinkError::Io(_) => Streaming::LinkDown(lost(error)),
        _ => Streaming::Ended(lost(error)),
    }
}

/// The link's end by an error, with its causes (the run before it is kept).
fn lost(error: impl std::error::Error) -> Ended {
    let mut text = error.to_string();
    let mut cause = std::error::Error::source(&error);
    while let Some(c) = cause {
        text.push_str(&format!(": {c}"));
        cause = c.source();
    }
    tracing::warn!("the board link was lost: {text}");
    Ended::LinkLost(text)
}

/// The localizer fed by the link, and what it has seen.
struct Live<'m> {
    localizer: Localizer<'m>,
    decoder: BoardDecoder,
    clock: Option<BoardClock>,
    host_zero: Instant,
    host_baud: u32,
    last_measurement: Instant,
    status: Status,
    // The run as MCAP, as it goes (dropped, with a warning, if writing it fails).
    mcap: Option<LiveLog>,
}

/// The live run's MCAP file.
type LiveLog = McapLog<std::io::BufWriter<std::fs::File>>;

impl<'m> Live<'m> {
    fn new(method: Method<'m>, config: &LiveConfig, units: BoardUnits) -> Self {
        let now = Instant::now();
        Self {
            mcap: None,
            localizer: Localizer::new(config.localizer, method, config.radar),
            decoder: BoardDecoder::new(units),
            clock: None,
            host_zero: now,
            host_baud: config.configure.host_baud,
            last_measurement: now,
            status: Status::default(),
        }
    }

    /// Host time, ns, as the pings carry it.
    fn host_ns(&self) -> u64 {
        self.host_zero.elapsed().as_nanos() as u64
    }

    /// One message from the board, which came in a frame of `frame_len` bytes (0 where it
    /// does not matter: only a `TimeSync` needs it).
    fn take(&mut self, message: BoardMessage, frame_len: usize) {
        self.status.messages += 1;
        match &message {
            BoardMessage::Hello(hello) => {
                self.clock = Some(BoardClock::new(f64::from(hello.clock_hz)));
            }
            BoardMessage::TimeSync(reply) => {
                let exchange = Exchange::new(reply, self.host_ns(), frame_len, self.host_baud);
                if let Some(clock) = &mut self.clock {
                    // A refused exchange is counted by the clock and changes nothing.
                    let _ = clock.observe(exchange);
                    self.status.clock = clock.estimate().copied();
                }
            }
            _ => {}
        }
        for measurement in self.decoder.decode(&message) {
            self.localize(measurement);
        }
    }

    /// One measurement through the localizer, logged, its events counted.
    fn localize(&mut self, measurement: Measurement) {
        self.last_measurement = Instant::now();
        self.log(|log| log.measurement(&measurement));
        let started = Instant::now();
        for event in self.localizer.push(measurement) {
            match event {
                Event::Keyframe { pose, .. } => {
                    self.log(|log| log.pose(&pose));
                    self.status.keyframes += 1;
                    self.status.latest_pose = Some(pose);
                }
                Event::Closure(_) => self.status.closures += 1,
            }
        }
        let ms = 1e3 * started.elapsed().as_secs_f64();
        self.status.latency_ms_max = self.status.latency_ms_max.max(ms);
    }

    /// Streams until `stop`, the link's end or a board's restart, pinging and reporting as
    /// it goes.
    async fn stream<R: AsyncRead + Unpin, W: AsyncWrite + Unpin>(
        &mut self,
        link: &mut BoardSession<R, W>,
        config: &LiveConfig,
        mut stop: std::pin::Pin<&mut impl Future<Output = ()>>,
        on_status: &mut impl FnMut(&Status),
    ) -> Streaming {
        let mut ping = tokio::time::interval(config.ping_interval);
        let mut report = tokio::time::interval(config.status_interval);
        report.tick().await;
        loop {
            // `BoardReader::next` is cancel-safe: losing the race to a timer drops nothing.
            tokio::select! {
                biased;
                _ = &mut stop => return Streaming::Ended(Ended::Stopped),
                _ = ping.tick() => {
                    let host_send_ns = self.host_ns();
                    let ping = HostMessage::Ping(Ping { host_send_ns });
                    if let Err(e) = link.writer.send(ping).await {
                        return link_failed(e);
                    }
                }
                _ = report.tick() => {
                    self.refresh(link);
                    on_status(&self.status);
                    self.status.latency_ms_max = 0.0;
                    if self.status.silent_s > config.restart_silent_after.as_secs_f64() {
                        return Streaming::Silent;
                    }
                }
                event = link.reader.next() => match event {
                    Err(e) => return link_failed(e),
                    Ok(None) => return Streaming::LinkDown(Ended::LinkClosed),
                    Ok(Some(LinkEvent::Damaged(_))) => self.status.damaged_frames += 1,
                    Ok(Some(LinkEvent::Message(envelope, _))) => {
                        let hello = matches!(envelope.message, BoardMessage::Hello(_));
                        self.take(envelope.message, link.reader.last_frame_len());
                        if hello {
                            return Streaming::BoardRestarted;
                        }
                    }
                },
            }
        }
    }

    /// The status's link figures, from the reader.
    fn refresh<R: AsyncRead + Unpin, W>(&mut self, link: &BoardSession<R, W>) {
        let sequences = link.reader.sequences();
        self.status.lost = Stream::ALL.iter().map(|&s| sequences.counts(s).lost).sum();
        self.status.elapsed_s = self.host_zero.elapsed().as_secs_f64();
        self.status.silent_s = self.last_measurement.elapsed().as_secs_f64();
    }

    /// Writes to the MCAP log, if there is one; one that fails is closed, said once.
    fn log(&mut self, write: impl FnOnce(&mut LiveLog) -> Result<(), McapLogError>) {
        if let Some(log) = &mut self.mcap {
            if let Err(e) = write(log) {
                tracing::warn!("the MCAP log stops here: {e}");
                self.mcap = None;
            }
        }
    }

    /// The smoothed run and everything counted (and the MCAP log closed with it).
    fn finish<R: AsyncRead + Unpin, W>(
        mut self,
        link: &BoardSession<R, W>,
        ended: Ended,
    ) -> LiveRun {
        self.refresh(link);
        let run = self.localizer.finish();
        if let Some(Err(e)) = self.mcap.map(|log| log.finish(&run)) {
            tracing::warn!("the MCAP log was not closed: {e}");
        }
        LiveRun {
            run,
            status: self.status,
            clock: self.clock.unwrap_or_else(|| BoardClock::new(1e6)),
            sequences: link.reader.sequences().clone(),
            frames: link.reader.frame_counts(),
            ended,
        }
    }
}
