//! One `quadpipe up` per instance: each holds a name only one process can bind, so that two
//! started at the same moment cannot both find the instance unused before either child exists.

use super::CliError;
use std::os::linux::net::SocketAddrExt;
use std::os::unix::net::{SocketAddr, UnixListener};

/// Held (and never listened on) for the whole run; the kernel frees the name when the process
/// ends however it ends, so a killed `up` leaves nothing to clean. An abstract Unix socket name:
/// no file, and the same name for every user on the machine. The socket is close-on-exec, so
/// the children do not hold it.
pub struct InstanceClaim {
    _socket: Option<UnixListener>,
}

impl InstanceClaim {
    pub fn take(instance: &str) -> Result<Self, CliError> {
        let name = format!("quadpipe-up/{instance}");
        let bound = SocketAddr::from_abstract_name(name.as_bytes()).and_then(|at| UnixListener::bind_addr(&at));
        match bound {
            Ok(socket) => Ok(Self { _socket: Some(socket) }),
            Err(e) if e.kind() == std::io::ErrorKind::AddrInUse => Err(CliError::Failed(format!(
                "instance {instance:?} is being flown by another `quadpipe up`; stop it or pass --instance NAME"
            ))),
            Err(e) => {
                quadpipe_shared::stderr_line!(
                    "up: warning: cannot claim instance {instance:?} ({e}): a second `up` started at this moment \
                     would not be refused"
                );
                Ok(Self { _socket: None })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::InstanceClaim;

    #[test]
    fn a_second_claim_on_an_instance_is_refused_until_the_first_is_dropped() {
        let instance = format!("claim-test-{}", std::process::id());
        let first = InstanceClaim::take(&instance).expect("the first claim is taken");
        let said = InstanceClaim::take(&instance).err().expect("a second claim was taken").to_string();
        assert!(said.contains("is being flown by another `quadpipe up`"), "{said}");
        assert!(InstanceClaim::take(&format!("{instance}-other")).is_ok(), "another instance was refused");
        drop(first);
        assert!(InstanceClaim::take(&instance).is_ok(), "the claim outlived its holder");
    }
}
