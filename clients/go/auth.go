package mpcclient

import (
	"bytes"
	"crypto/hmac"
	"crypto/sha256"
	"encoding/binary"
	"encoding/hex"
	"errors"
	"fmt"
	"os"
	"regexp"
	"strconv"
	"strings"
	"sync"
	"time"
)

// Authentication (docs/PROTOCOL.md, section 6): with a key, every request
// carries a counter and an HMAC-SHA256 tag, and every reply is believed only
// with a valid tag for the request's counter.

const (
	KeyBytes     = 32 // bytes of a server key
	TrailerBytes = 40 // u64 counter + 32-byte tag after a datagram
	authByte     = 12 // header byte that is 1 when a trailer follows
	CodeStale    = 1002
	CodeAuth     = 1003
)

// ErrAuthentication: a reply did not carry a valid tag for the request.
var ErrAuthentication = errors.New("mpcclient: reply without a valid tag for this request")

// RefusalError: with a key, no reply with a valid tag came, but an
// unauthenticated error reply did (anyone can send one, so it is not
// believed as the server's answer). Code 1003 "wrong tag" usually means the
// key is not the server's. errors.Is(err, ErrAuthentication) holds.
type RefusalError struct {
	Code    int
	Message string
}

func (e *RefusalError) Error() string {
	return fmt.Sprintf("%v; an unauthenticated error reply came, not believed: %d %s (is the key the server's?)",
		ErrAuthentication, e.Code, e.Message)
}

// Unwrap makes errors.Is(err, ErrAuthentication) true.
func (e *RefusalError) Unwrap() error { return ErrAuthentication }

// ReadKeyFile reads a key file: 64 hex digits (whitespace around them allowed).
func ReadKeyFile(path string) ([]byte, error) {
	b, err := os.ReadFile(path)
	if err != nil {
		return nil, err
	}
	s := strings.TrimSpace(string(b))
	k, err := hex.DecodeString(s)
	if err != nil || len(k) != KeyBytes {
		return nil, fmt.Errorf("mpcclient: key file %s: expected 64 hex digits (a 32-byte key)", path)
	}
	return k, nil
}

func checkKey(key []byte) error {
	if key != nil && len(key) != KeyBytes {
		return fmt.Errorf("mpcclient: a key has %d bytes, got %d", KeyBytes, len(key))
	}
	return nil
}

// counter hands out strictly increasing counters starting at the wall clock in microseconds.
type counter struct {
	mu   sync.Mutex
	last uint64
}

func (c *counter) next() uint64 {
	c.mu.Lock()
	defer c.mu.Unlock()
	now := uint64(time.Now().UnixMicro())
	if now > c.last {
		c.last = now
	} else {
		c.last++
	}
	return c.last
}

func tag(key, msg []byte) []byte {
	m := hmac.New(sha256.New, key)
	m.Write(msg)
	return m.Sum(nil)
}

// SignDatagram returns msg with header byte 12 set and the trailer (counter, tag) appended.
func SignDatagram(key, msg []byte, counter uint64) []byte {
	out := make([]byte, len(msg), len(msg)+TrailerBytes)
	copy(out, msg)
	out[authByte] = 1
	out = binary.LittleEndian.AppendUint64(out, counter)
	return append(out, tag(key, out)...)
}

// VerifyDatagram checks a signed datagram; it returns the counter and the
// datagram without its trailer (byte 12 cleared), or ok = false.
func VerifyDatagram(key, d []byte) (uint64, []byte, bool) {
	if len(d) < HeaderBytes+TrailerBytes || d[authByte] != 1 {
		return 0, nil, false
	}
	body, t := d[:len(d)-32], d[len(d)-32:]
	if !hmac.Equal(tag(key, body), t) {
		return 0, nil, false
	}
	c := binary.LittleEndian.Uint64(body[len(body)-8:])
	plain := append([]byte(nil), body[:len(body)-8]...)
	plain[authByte] = 0
	return c, plain, true
}

var zeros64 = bytes.Repeat([]byte("0"), 64)

// SignJSON adds "counter" and "tag" to the JSON object doc (the tag over the
// document with its 64 digits as zeros).
func SignJSON(key, doc []byte, counter uint64) ([]byte, error) {
	doc = bytes.TrimSpace(doc)
	if len(doc) < 2 || doc[len(doc)-1] != '}' {
		return nil, errors.New("mpcclient: only a JSON object can carry a tag")
	}
	head := append(append([]byte(nil), doc[:len(doc)-1]...), []byte(fmt.Sprintf(`,"counter":%d,"tag":"`, counter))...)
	full := append(append(append([]byte(nil), head...), zeros64...), '"', '}')
	t := hex.EncodeToString(tag(key, full))
	return append(append(head, t...), '"', '}'), nil
}

var replyTag = regexp.MustCompile(`,"counter":([0-9]+),"tag":"([0-9a-f]{64})"}$`)

// VerifyJSON checks a signed JSON reply; it returns its counter, or ok = false.
func VerifyJSON(key, raw []byte) (uint64, bool) {
	m := replyTag.FindSubmatchIndex(raw)
	if m == nil {
		return 0, false
	}
	doc := append(append(append([]byte(nil), raw[:m[4]]...), zeros64...), raw[m[5]:]...)
	want := hex.EncodeToString(tag(key, doc))
	if !hmac.Equal([]byte(want), raw[m[4]:m[5]]) {
		return 0, false
	}
	c, err := strconv.ParseUint(string(raw[m[2]:m[3]]), 10, 64)
	return c, err == nil
}
