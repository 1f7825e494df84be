package mpcclient

import (
	"errors"
	"net"
	"os"
	"sync"
	"time"
)

// UDPClient talks the binary UDP protocol over one connected socket. It is
// safe for concurrent use (requests are serialised).
type UDPClient struct {
	conn    *net.UDPConn
	mu      sync.Mutex
	nextID  uint32
	buf     []byte
	Timeout time.Duration // per attempt
	// Retries is the number of extra attempts after a timeout. A retried
	// warm-start solve may be solved twice by the server (the reply was
	// late, not lost), which moves its warm start: keep 0 when that matters.
	Retries int
	// Key, when set (32 bytes, the server's --key), signs every request and
	// refuses replies without a valid tag (docs/PROTOCOL.md section 6).
	Key     []byte
	counter counter
}

// DialUDP connects a UDP client to addr ("127.0.0.1:8334").
func DialUDP(addr string, timeout time.Duration) (*UDPClient, error) {
	ua, err := net.ResolveUDPAddr("udp", addr)
	if err != nil {
		return nil, err
	}
	conn, err := net.DialUDP("udp", nil, ua)
	if err != nil {
		return nil, err
	}
	if timeout <= 0 {
		timeout = time.Second
	}
	return &UDPClient{conn: conn, Timeout: timeout, buf: make([]byte, MaxDatagram+1)}, nil
}

// Close closes the socket.
func (c *UDPClient) Close() error { return c.conn.Close() }

func (c *UDPClient) id() uint32 {
	c.nextID++
	if c.nextID == 0 {
		c.nextID = 1
	}
	return c.nextID
}

// Exchange sends one datagram and returns the reply carrying id; any other
// datagram (another id, id 0, not this protocol; with a key, one without a
// valid tag for this attempt's counter) is dropped. Each attempt waits
// Timeout in all, however many datagrams arrive. With a key, an
// unauthenticated error reply is not the server's answer: when no signed
// reply comes, the error is a *RefusalError saying what it claimed.
func (c *UDPClient) Exchange(msg []byte, id uint32) ([]byte, error) {
	c.mu.Lock()
	defer c.mu.Unlock()
	return c.exchange(msg, id)
}

func (c *UDPClient) exchange(msg []byte, id uint32) ([]byte, error) {
	if err := checkKey(c.Key); err != nil {
		return nil, err
	}
	var refusal *RefusalError
	resigned := false
	for attempt := 0; attempt <= c.Retries; attempt++ {
		out, cnt, client := msg, uint64(0), uint64(0)
		if c.Key != nil {
			var epoch uint64
			client, epoch = c.counter.ids()
			cnt = c.counter.next()
			out = SignDatagram(c.Key, msg, Trailer{client, epoch, cnt})
		}
		if _, err := c.conn.Write(out); err != nil {
			return nil, err
		}
		deadline := time.Now().Add(c.Timeout)
		if err := c.conn.SetReadDeadline(deadline); err != nil {
			return nil, err
		}
		for {
			n, err := c.conn.Read(c.buf)
			if err != nil {
				if errors.Is(err, os.ErrDeadlineExceeded) {
					break
				}
				return nil, err
			}
			r := c.buf[:n]
			if n > MaxDatagram {
				return nil, malformed("reply larger than a datagram")
			}
			if n < HeaderBytes || [SIZE_MAGIC]byte(r[AT_MAGIC:AT_MAGIC+SIZE_MAGIC]) != Magic || id == 0 || RequestID(r) != id {
				continue // not an answer to this request
			}
			if c.Key == nil {
				return append([]byte(nil), r...), nil
			}
			if got, plain, ok := VerifyDatagram(c.Key, r); ok && got.Counter == cnt && got.Client == client {
				c.counter.learn(got.Epoch)
				if !resigned && plain[AT_TYPE] == TypeError && len(plain) >= ErrorFixedBytes && le.Uint32(plain[AT_ERR_CODE:]) == CodeEpoch {
					resigned = true // a new server epoch: sign again for it
					attempt--
					break
				}
				return plain, nil
			}
			if r[AT_TYPE] == TypeError && r[AT_AUTH] == 0 {
				if se, err := DecodeError(r); err == nil {
					refusal = &RefusalError{Code: se.Code, Message: se.Message} // not believed
				}
			}
			// not from the server, or not for this request: ignored
		}
	}
	if refusal != nil {
		return nil, refusal
	}
	return nil, ErrTimeout
}

// Ping asks for the solver's name and dimensions.
func (c *UDPClient) Ping() (*Pong, error) {
	c.mu.Lock()
	defer c.mu.Unlock()
	id := c.id()
	r, err := c.exchange(EncodePing(id), id)
	if err != nil {
		return nil, err
	}
	return DecodePong(r)
}

// Solve sends one solve request; a server error is returned as *ServerError.
func (c *UDPClient) Solve(req Request) (*Result, error) {
	c.mu.Lock()
	defer c.mu.Unlock()
	id := c.id()
	msg, err := EncodeSolve(req, id)
	if err != nil {
		return nil, err
	}
	r, err := c.exchange(msg, id)
	if err != nil {
		return nil, err
	}
	return DecodeSolveReply(r)
}
