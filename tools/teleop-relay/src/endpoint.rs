//! Endpoints as zenoh writes them: `tcp/HOST:PORT`, `udp/HOST:PORT`, `tls/HOST:PORT`,
//! `quic/HOST:PORT`.

use std::net::{SocketAddr, ToSocketAddrs};
use std::sync::{Arc, Mutex};

/// The relay's protocol of an endpoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Protocol {
    /// zenoh over TCP.
    Tcp,
    /// zenoh over TLS (relayed as TCP, cut into TLS records).
    Tls,
    /// zenoh over UDP.
    Udp,
    /// zenoh over QUIC (the secure profile; relayed as UDP datagrams, which QUIC encrypts
    /// end to end: the relay reads nothing of them).
    Quic,
}

impl Protocol {
    /// Whether the relay carries it as datagrams (UDP, QUIC) rather than as a stream.
    pub fn is_datagram(self) -> bool {
        matches!(self, Self::Udp | Self::Quic)
    }
}

/// A parsed endpoint.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Endpoint {
    /// Its protocol.
    pub protocol: Protocol,
    /// `HOST:PORT` as given.
    pub address: String,
}

/// An endpoint that cannot be used.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("{endpoint:?}: {reason}")]
pub struct EndpointError {
    /// The text given.
    pub endpoint: String,
    /// What is wrong.
    pub reason: String,
}

impl Endpoint {
    /// Parses `PROTO/HOST:PORT` (zenoh's `#...` options after the address are ignored).
    pub fn parse(text: &str) -> Result<Self, EndpointError> {
        let err = |reason: &str| EndpointError {
            endpoint: text.to_owned(),
            reason: reason.to_owned(),
        };
        let (proto, rest) = text
            .split_once('/')
            .ok_or_else(|| err("expected PROTOCOL/HOST:PORT, e.g. tcp/127.0.0.1:7447"))?;
        let protocol = match proto {
            "tcp" => Protocol::Tcp,
            "tls" => Protocol::Tls,
            "udp" => Protocol::Udp,
            "quic" => Protocol::Quic,
            _ => return Err(err("the relay forwards tcp, tls, udp and quic endpoints")),
        };
        let address = rest.split('#').next().unwrap_or(rest).to_owned();
        let (host, port) = address
            .rsplit_once(':')
            .ok_or_else(|| err("no port: expected HOST:PORT"))?;
        if host.is_empty() {
            return Err(err("no host"));
        }
        port.parse::<u16>()
            .map_err(|_| err("the port is not a number in 0..65535"))?;
        Ok(Self { protocol, address })
    }

    /// Resolves the address (the first result).
    pub fn resolve(&self) -> Result<SocketAddr, EndpointError> {
        let err = |reason: String| EndpointError {
            endpoint: self.address.clone(),
            reason,
        };
        self.address
            .to_socket_addrs()
            .map_err(|e| err(format!("cannot resolve: {e}")))?
            .next()
            .ok_or_else(|| err("resolves to no address".into()))
    }

    /// `tcp`, `tls`, `udp` or `quic`.
    pub fn protocol_name(&self) -> &'static str {
        match self.protocol {
            Protocol::Tcp => "tcp",
            Protocol::Tls => "tls",
            Protocol::Udp => "udp",
            Protocol::Quic => "quic",
        }
    }
}

/// Where the relay dials: a name resolved anew for each connection (TCP) or flow (UDP), since
/// a container that restarts may come back at another address under the same name, or a
/// fixed address. When a name does not resolve, the last address it resolved to is used.
#[derive(Clone, Debug)]
pub struct Forward {
    name: Option<String>,
    last: Arc<Mutex<SocketAddr>>,
}

impl Forward {
    /// `endpoint`'s name, which resolved to `first` at start-up.
    pub fn named(endpoint: &Endpoint, first: SocketAddr) -> Self {
        Self {
            name: Some(endpoint.address.clone()),
            last: Arc::new(Mutex::new(first)),
        }
    }

    /// The address to dial now (resolving the name again; logged when it moved).
    pub fn addr(&self) -> SocketAddr {
        let mut last = self.last.lock().unwrap_or_else(|p| p.into_inner());
        let Some(name) = &self.name else {
            return *last;
        };
        match name.to_socket_addrs().map(|mut a| a.next()) {
            Ok(Some(a)) => {
                if a != *last {
                    tracing::info!("forward endpoint {name} now resolves to {a} (was {last})");
                    *last = a;
                }
            }
            Ok(None) | Err(_) => {
                tracing::warn!("forward endpoint {name} does not resolve now; dialling {last}");
            }
        }
        *last
    }
}

impl From<SocketAddr> for Forward {
    fn from(a: SocketAddr) -> Self {
        Self {
            name: None,
            last: Arc::new(Mutex::new(a)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_zenoh_endpoints() {
        let e = Endpoint::parse("tcp/127.0.0.1:7447").unwrap();
        assert_eq!(
            (e.protocol, e.address.as_str()),
            (Protocol::Tcp, "127.0.0.1:7447")
        );
        assert_eq!(
            Endpoint::parse("udp/[::1]:7447#iface=lo").unwrap().address,
            "[::1]:7447"
        );
        assert!(
            Endpoint::parse("127.0.0.1:7447")
                .unwrap_err()
                .reason
                .contains("PROTOCOL/")
        );
        assert!(
            Endpoint::parse("serial//dev/ttyUSB0")
                .unwrap_err()
                .reason
                .contains("tcp, tls, udp and quic")
        );
        assert!(
            Endpoint::parse("tcp/h:99999")
                .unwrap_err()
                .reason
                .contains("port")
        );
        assert!(
            Endpoint::parse("tcp/:7")
                .unwrap_err()
                .reason
                .contains("host")
        );
        assert!(
            Endpoint::parse("tcp/no.such.host.invalid:7")
                .unwrap()
                .resolve()
                .is_err()
        );
    }

    #[test]
    fn a_forward_name_is_resolved_again_and_keeps_its_last_address() {
        let e = Endpoint::parse("tcp/localhost:7447").unwrap();
        let first: SocketAddr = "192.0.2.1:7447".parse().unwrap();
        let f = Forward::named(&e, first);
        // localhost resolves to a loopback address, not the start-up one.
        assert!(f.addr().ip().is_loopback());
        let gone = Forward::named(
            &Endpoint::parse("tcp/no.such.host.invalid:7").unwrap(),
            first,
        );
        assert_eq!(gone.addr(), first);
        assert_eq!(Forward::from(first).addr(), first);
    }
}
