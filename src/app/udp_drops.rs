//! Datagrams the kernel dropped before radloc read them (a full socket receive buffer),
//! read from `/proc/net/udp` and `/proc/net/udp6` by the socket's inode: the `drops`
//! column counts exactly those for one socket. No unsafe code, no socket option needed
//! (`SO_RXQ_OVFL` would carry the same counter in every datagram's control message).
//! `None` where `/proc` is not there (not Linux): the report then says they are not counted.

use std::os::fd::AsRawFd;

/// The inode of the socket behind `fd` (`/proc/self/fd/N` reads `socket:[INODE]`).
pub fn socket_inode<F: AsRawFd>(socket: &F) -> Option<u64> {
    let link = std::fs::read_link(format!("/proc/self/fd/{}", socket.as_raw_fd())).ok()?;
    let text = link.to_str()?;
    text.strip_prefix("socket:[")?
        .strip_suffix(']')?
        .parse()
        .ok()
}

/// The kernel's drop count for the UDP socket with `inode`.
pub fn kernel_drops(inode: u64) -> Option<u64> {
    ["/proc/net/udp", "/proc/net/udp6"]
        .iter()
        .filter_map(|p| std::fs::read_to_string(p).ok())
        .find_map(|table| drops_in_table(&table, inode))
}

/// The `drops` column (the last) of the row whose `inode` column (the tenth) is `inode`.
fn drops_in_table(table: &str, inode: u64) -> Option<u64> {
    table.lines().skip(1).find_map(|row| {
        let cols: Vec<&str> = row.split_whitespace().collect();
        let this: u64 = cols.get(9)?.parse().ok()?;
        (this == inode).then(|| cols.last()?.parse().ok())?
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_drops_column_is_read_from_the_row_of_the_socket() {
        let table = "   sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode ref pointer drops\n\
            1: 0100007F:1F90 00000000:0000 07 00000000:00000000 00:00000000 00000000     0        0 4242 2 0000000000000000 17\n\
            2: 0100007F:1F91 00000000:0000 07 00000000:00000000 00:00000000 00000000     0        0 4243 2 0000000000000000 5\n";
        assert_eq!(drops_in_table(table, 4242), Some(17));
        assert_eq!(drops_in_table(table, 4243), Some(5));
        assert_eq!(drops_in_table(table, 1), None);
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_bound_socket_is_found_with_no_drops() {
        let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let inode = socket_inode(&socket).expect("/proc/self/fd names the socket");
        assert_eq!(kernel_drops(inode), Some(0));
    }
}
