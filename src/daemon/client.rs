//! A blocking client for the daemon's API (the CLI and tests use it). Replies are read into
//! the API's own types ([`Answer`]); [`Client::request`] keeps the JSON as sent, for tests
//! of the wire format.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::time::Duration;

use serde_json::Value;
use thiserror::Error;

use super::api::{Answer, DaemonStatus, Event, JobList, Reply, Request};

#[derive(Debug, Error)]
pub enum ClientError {
    #[error("{target}: {error}")]
    Connect {
        target: String,
        error: std::io::Error,
    },
    #[error("connection: {0}")]
    Io(std::io::Error),
    #[error("the daemon closed the connection")]
    Closed,
    #[error("the daemon sent something that is not JSON: {0}")]
    Garbled(String),
    /// The daemon answered `ok: false`.
    #[error("{0}")]
    Refused(String),
}

impl From<std::io::Error> for ClientError {
    // Not `#[from]`: that would also make it the error's source and print it twice.
    fn from(e: std::io::Error) -> Self {
        ClientError::Io(e)
    }
}

trait Stream: std::io::Read + Write + Send {
    fn set_read_timeout(&self, t: Option<Duration>) -> std::io::Result<()>;
}
impl Stream for UnixStream {
    fn set_read_timeout(&self, t: Option<Duration>) -> std::io::Result<()> {
        UnixStream::set_read_timeout(self, t)
    }
}
impl Stream for TcpStream {
    fn set_read_timeout(&self, t: Option<Duration>) -> std::io::Result<()> {
        TcpStream::set_read_timeout(self, t)
    }
}

pub struct Client {
    reader: BufReader<Box<dyn Stream>>,
    writer: Box<dyn Stream>,
    token: Option<String>,
}

impl Client {
    pub fn unix(path: &Path) -> Result<Client, ClientError> {
        let s = UnixStream::connect(path).map_err(|error| ClientError::Connect {
            target: path.display().to_string(),
            error,
        })?;
        let w = s.try_clone()?;
        Ok(Client {
            reader: BufReader::new(Box::new(s)),
            writer: Box::new(w),
            token: None,
        })
    }

    pub fn tcp(addr: &str, token: String) -> Result<Client, ClientError> {
        let s = TcpStream::connect(addr).map_err(|error| ClientError::Connect {
            target: addr.to_string(),
            error,
        })?;
        let w = s.try_clone()?;
        Ok(Client {
            reader: BufReader::new(Box::new(s)),
            writer: Box::new(w),
            token: Some(token),
        })
    }

    /// Gives up on a reply after `t` (`None`: wait forever, the default).
    pub fn set_timeout(&mut self, t: Option<Duration>) -> Result<(), ClientError> {
        self.reader.get_ref().set_read_timeout(t)?;
        Ok(())
    }

    /// Sends one raw line (tests use it for malformed input) and reads the reply.
    pub fn raw(&mut self, line: &[u8]) -> Result<Value, ClientError> {
        self.writer.write_all(line)?;
        self.writer.write_all(b"\n")?;
        self.writer.flush()?;
        self.read_value()
    }

    fn read_value(&mut self) -> Result<Value, ClientError> {
        let mut line = String::new();
        if self.reader.read_line(&mut line)? == 0 {
            return Err(ClientError::Closed);
        }
        serde_json::from_str(&line).map_err(|_| ClientError::Garbled(line.trim().to_string()))
    }

    /// Sends a request; returns the reply's JSON when it is `ok`, the daemon's message
    /// otherwise.
    pub fn request(&mut self, req: &Request) -> Result<Value, ClientError> {
        self.exchange(req).map(|(v, _)| v)
    }

    /// Sends a request; returns its answer when it is `ok`, the daemon's message otherwise.
    pub fn call(&mut self, req: &Request) -> Result<Answer, ClientError> {
        self.exchange(req).map(|(_, a)| a)
    }

    fn exchange(&mut self, req: &Request) -> Result<(Value, Answer), ClientError> {
        let mut v = serde_json::to_value(req).map_err(|e| ClientError::Garbled(e.to_string()))?;
        if let (Some(t), Some(o)) = (&self.token, v.as_object_mut()) {
            o.insert("token".into(), Value::String(t.clone()));
        }
        let reply = self.raw(v.to_string().as_bytes())?;
        match Reply::parse(req, reply.clone()) {
            Ok(Reply::Ok(answer)) => Ok((reply, answer)),
            Ok(Reply::Err(msg)) => Err(ClientError::Refused(msg)),
            Err(_) => Err(ClientError::Garbled(reply.to_string())),
        }
    }

    pub fn status(&mut self) -> Result<DaemonStatus, ClientError> {
        match self.call(&Request::Status)? {
            Answer::Status(s) => Ok(s.status),
            other => Err(ClientError::Garbled(format!("{other:?}"))),
        }
    }

    pub fn jobs(&mut self) -> Result<JobList, ClientError> {
        match self.call(&Request::Jobs)? {
            Answer::Jobs(list) => Ok(list),
            other => Err(ClientError::Garbled(format!("{other:?}"))),
        }
    }

    /// After `subscribe`: the next event, `Ok(None)` when the daemon closes.
    pub fn next_event(&mut self) -> Result<Option<Event>, ClientError> {
        match self.read_value() {
            Ok(v) => serde_json::from_value(v.clone())
                .map(Some)
                .map_err(|_| ClientError::Garbled(v.to_string())),
            Err(ClientError::Closed) => Ok(None),
            Err(e) => Err(e),
        }
    }
}
