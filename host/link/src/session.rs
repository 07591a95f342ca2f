//! A board session: commands sent and their answers awaited, on top of the link's reader
//! and writer. Live localization and recording both start and stop the board with it.

use std::time::Duration;

use groundenc_protocol::{BoardMessage, Configure, HostMessage, NackReason};
use tokio::io::{AsyncRead, AsyncWrite};

use crate::{BoardReader, CommandWriter, LinkError, LinkEvent};

/// Times a `Stop` or `Configure` is sent again within its timeout when unanswered.
const RESENDS: u32 = 2;

/// Why a command did not go through.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The link failed (I/O, or a board of another dialect).
    #[error(transparent)]
    Link(#[from] LinkError),
    /// The board refused a command.
    #[error("the board refused {command}: {reason:?}")]
    Refused {
        /// The command.
        command: &'static str,
        /// Its reason.
        reason: NackReason,
    },
    /// The board did not answer in time.
    #[error(
        "the board did not answer {command} within {timeout_s} s: is it powered, running \
         groundenc's firmware, and at this baud rate?"
    )]
    NoAnswer {
        /// The command.
        command: &'static str,
        /// How long it was given, s.
        timeout_s: f64,
    },
    /// The link closed while waiting for an answer.
    #[error("the link closed while waiting for the board to answer {0}")]
    Closed(&'static str),
}

/// The board's link: its reader and writer, and how long an answer may take.
pub struct BoardSession<R, W> {
    /// What the board sends.
    pub reader: BoardReader<R>,
    /// What the host sends.
    pub writer: CommandWriter<W>,
    /// How long the board may take to answer a command.
    pub timeout: Duration,
    // What the last `start` configured, for a board that restarts mid-stream.
    configured: Option<Configure>,
}

impl<R: AsyncRead + Unpin, W: AsyncWrite + Unpin> BoardSession<R, W> {
    /// A session over a board's reader and writer.
    pub fn new(reader: BoardReader<R>, writer: CommandWriter<W>, timeout: Duration) -> Self {
        Self {
            reader,
            writer,
            timeout,
            configured: None,
        }
    }

    /// Stops the board (a board left streaming refuses `Configure`), configures it and
    /// starts it; returns once it said `Hello` and acknowledged `Start`. What arrives
    /// meanwhile goes to `other`, the `Hello` among it.
    pub async fn start(
        &mut self,
        configure: &Configure,
        mut other: impl FnMut(BoardMessage),
    ) -> Result<(), SessionError> {
        self.configured = Some(configure.clone());
        self.command(HostMessage::Stop, "Stop", |_| {}).await?;
        let configure = HostMessage::Configure(configure.clone());
        self.command(configure, "Configure", |_| {}).await?;
        let mut hello = false;
        self.command(HostMessage::Start, "Start", |m| {
            hello |= matches!(m, BoardMessage::Hello(_));
            other(m)
        })
        .await?;
        if !hello {
            return Err(SessionError::NoAnswer {
                command: "Start with a Hello",
                timeout_s: self.timeout.as_secs_f64(),
            });
        }
        Ok(())
    }

    /// Starts a board that said `Hello` mid-stream again, as the last [`start`] configured
    /// it: it rebooted, and a rebooted board waits to be configured. What arrives meanwhile
    /// goes to `other`.
    ///
    /// [`start`]: Self::start
    pub async fn restart(&mut self, other: impl FnMut(BoardMessage)) -> Result<(), SessionError> {
        let configure = self.configured.clone().unwrap_or_default();
        tracing::warn!("the board said Hello mid-stream (it restarted): starting it again");
        self.start(&configure, other).await
    }

    /// Sends a command and waits for its `Ack`; every other message goes to `other`. A
    /// `Stop` or `Configure` unanswered for a third of the timeout is sent again (its frame
    /// lost on the line, or the board still booting), and an `Ack` to any copy answers it;
    /// a `Start` is sent once, since a second would start the streams again.
    pub async fn command(
        &mut self,
        message: HostMessage,
        name: &'static str,
        mut other: impl FnMut(BoardMessage),
    ) -> Result<(), SessionError> {
        let copies: u32 = match message {
            HostMessage::Stop | HostMessage::Configure(_) => RESENDS + 1,
            _ => 1,
        };
        let deadline = tokio::time::Instant::now() + self.timeout;
        let wait = self.timeout / copies;
        let mut sent = Vec::new();
        while sent.len() < copies as usize {
            if !sent.is_empty() {
                tracing::debug!("{name} unanswered: sent again");
            }
            sent.push(self.writer.send(message.clone()).await?);
            let until = if sent.len() == copies as usize {
                deadline
            } else {
                (tokio::time::Instant::now() + wait).min(deadline)
            };
            if let Some(answer) = self.answer(name, &sent, until, &mut other).await? {
                return answer.map_err(|reason| SessionError::Refused {
                    command: name,
                    reason,
                });
            }
        }
        Err(SessionError::NoAnswer {
            command: name,
            timeout_s: self.timeout.as_secs_f64(),
        })
    }

    /// The board's answer to command `name`, sent as the commands numbered `sent`, by
    /// `until`: `None` if none came; every other message goes to `other`.
    async fn answer(
        &mut self,
        name: &'static str,
        sent: &[u32],
        until: tokio::time::Instant,
        other: &mut impl FnMut(BoardMessage),
    ) -> Result<Option<Result<(), NackReason>>, SessionError> {
        loop {
            let Ok(event) = tokio::time::timeout_at(until, self.reader.next()).await else {
                return Ok(None);
            };
            match event? {
                None => return Err(SessionError::Closed(name)),
                Some(LinkEvent::Damaged(_)) => {}
                Some(LinkEvent::Message(envelope, _)) => match envelope.message {
                    BoardMessage::Ack(a) if sent.contains(&a.command_seq) => {
                        return Ok(Some(Ok(())))
                    }
                    BoardMessage::Nack(n) if n.command_seq.is_some_and(|s| sent.contains(&s)) => {
                        return Ok(Some(Err(n.reason)))
                    }
                    message => other(message),
                },
            }
        }
    }

    /// Reads until `stop` resolves or the link ends, telling `on_message` each message (a
    /// recording session: the reader's [`BoardReader::record_to`] keeps the bytes), starting
    /// the board again if it restarts, then stops the board if the link is still there.
    pub async fn stream_until(
        &mut self,
        stop: impl std::future::Future<Output = ()>,
        mut on_message: impl FnMut(BoardMessage),
    ) -> Result<Streamed, SessionError> {
        tokio::pin!(stop);
        let (mut damaged, mut restarts) = (0, 0);
        let ended = loop {
            let restarted = tokio::select! {
                biased;
                _ = &mut stop => break StreamEnd::Stopped,
                event = self.reader.next() => match event? {
                    None => break StreamEnd::LinkClosed,
                    Some(LinkEvent::Damaged(_)) => {
                        damaged += 1;
                        false
                    }
                    Some(LinkEvent::Message(envelope, _)) => {
                        let hello = matches!(envelope.message, BoardMessage::Hello(_));
                        on_message(envelope.message);
                        hello
                    }
                },
            };
            if restarted {
                restarts += 1;
                self.restart(&mut on_message).await?;
            }
        };
        if ended == StreamEnd::Stopped {
            self.command(HostMessage::Stop, "Stop", &mut on_message)
                .await?;
        }
        Ok(Streamed {
            ended,
            damaged,
            restarts,
        })
    }
}

/// Why streaming ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamEnd {
    /// The caller's stop signal; the board was stopped.
    Stopped,
    /// The link reached its end.
    LinkClosed,
}

/// What a [`BoardSession::stream_until`] saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Streamed {
    /// Why it ended.
    pub ended: StreamEnd,
    /// Frames damaged on the way.
    pub damaged: u64,
    /// Times the board said `Hello` mid-stream and was started again.
    pub restarts: u64,
}
