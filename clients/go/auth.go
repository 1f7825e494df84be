package mpcclient

import (
	"bytes"
	"crypto/hmac"
	"crypto/rand"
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
// carries the client's id, the server's epoch, a counter and an HMAC-SHA256
// tag, and every reply is believed only with a valid tag for the request's
// client id and counter. The epoch is learnt from the server's signed replies
// (a signed 1004 asks the client to sign again for it).

const (
	KeyBytes = 32 // bytes of a server key
	// TrailerBytes: u64 client id, u64 epoch, u64 counter, 32-byte tag after a datagram.
	TrailerBytes = AT_AUTH_TAG + SIZE_AUTH_TAG
	CodeStale    = 1002
	CodeAuth     = 1003
	CodeEpoch    = 1004 // signed for another server epoch: sign again for the reply's
	// KeyMinDistinct: a key with fewer different byte values is refused as weak.
	KeyMinDistinct = 8
)

// Trailer is what a signed datagram or JSON document carries besides its tag.
type Trailer struct {
	Client, Epoch, Counter uint64
}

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

// ReadKeyFile reads a key file: 64 hex digits (whitespace around them allowed). As the
// server, it refuses a file writable by its group or others, and a weak key.
func ReadKeyFile(path string) ([]byte, error) {
	st, err := os.Stat(path)
	if err != nil {
		return nil, err
	}
	if st.Mode().Perm()&0o022 != 0 {
		return nil, fmt.Errorf("mpcclient: key file %s is writable by its group or others (mode %03o): chmod 600 it",
			path, st.Mode().Perm())
	}
	b, err := os.ReadFile(path)
	if err != nil {
		return nil, err
	}
	s := strings.TrimSpace(string(b))
	k, err := hex.DecodeString(s)
	if err != nil || len(k) != KeyBytes || len(b) > 4096 {
		return nil, fmt.Errorf("mpcclient: key file %s: expected 64 hex digits (a 32-byte key)", path)
	}
	if WeakKey(k) {
		return nil, fmt.Errorf("mpcclient: key file %s holds a weak key (fewer than %d different byte values)",
			path, KeyMinDistinct)
	}
	return k, nil
}

// WeakKey is true for a trivially weak key: fewer than KeyMinDistinct different byte values,
// or its second half equal to its first (a short pattern repeated).
func WeakKey(k []byte) bool {
	seen := map[byte]bool{}
	for _, b := range k {
		seen[b] = true
	}
	return len(seen) < KeyMinDistinct || bytes.Equal(k[:len(k)/2], k[len(k)/2:])
}

func checkKey(key []byte) error {
	if key != nil && len(key) != KeyBytes {
		return fmt.Errorf("mpcclient: a key has %d bytes, got %d", KeyBytes, len(key))
	}
	return nil
}

// counter is a keyed client's identity: a random client id (drawn on first use), the
// server epoch from its last signed reply, and its counters 1, 2, 3, ... (consecutive, so
// that the server's window of 64 takes requests that overtake each other).
type counter struct {
	mu     sync.Mutex
	last   uint64
	client uint64
	epoch  uint64
}

// ids returns the client id (drawn on first use) and the epoch to sign for.
func (c *counter) ids() (uint64, uint64) {
	c.mu.Lock()
	defer c.mu.Unlock()
	for c.client == 0 {
		var b [8]byte
		if _, err := rand.Read(b[:]); err != nil {
			c.client = uint64(time.Now().UnixNano()) | 1
			break
		}
		c.client = binary.LittleEndian.Uint64(b[:])
	}
	return c.client, c.epoch
}

// learn keeps the epoch of a verified reply.
func (c *counter) learn(epoch uint64) {
	c.mu.Lock()
	c.epoch = epoch
	c.mu.Unlock()
}

func (c *counter) next() uint64 {
	c.mu.Lock()
	defer c.mu.Unlock()
	c.last++
	return c.last
}

func tag(key, msg []byte) []byte {
	m := hmac.New(sha256.New, key)
	m.Write(msg)
	return m.Sum(nil)
}

// SignDatagram returns msg with header byte 12 set and the trailer (client id, epoch,
// counter, tag) appended.
func SignDatagram(key, msg []byte, tr Trailer) []byte {
	n := len(msg)
	out := make([]byte, n+TrailerBytes)
	copy(out, msg)
	out[AT_AUTH] = 1
	binary.LittleEndian.PutUint64(out[n+AT_AUTH_CLIENT:], tr.Client)
	binary.LittleEndian.PutUint64(out[n+AT_AUTH_EPOCH:], tr.Epoch)
	binary.LittleEndian.PutUint64(out[n+AT_AUTH_COUNTER:], tr.Counter)
	copy(out[n+AT_AUTH_TAG:], tag(key, out[:n+AT_AUTH_TAG]))
	return out
}

// VerifyDatagram checks a signed datagram; it returns its trailer and the
// datagram without it (byte 12 cleared), or ok = false.
func VerifyDatagram(key, d []byte) (Trailer, []byte, bool) {
	if len(d) < HeaderBytes+TrailerBytes || d[AT_AUTH] != 1 {
		return Trailer{}, nil, false
	}
	n := len(d) - TrailerBytes // the plain message's length
	if !hmac.Equal(tag(key, d[:n+AT_AUTH_TAG]), d[n+AT_AUTH_TAG:]) {
		return Trailer{}, nil, false
	}
	tr := Trailer{binary.LittleEndian.Uint64(d[n+AT_AUTH_CLIENT:]), binary.LittleEndian.Uint64(d[n+AT_AUTH_EPOCH:]),
		binary.LittleEndian.Uint64(d[n+AT_AUTH_COUNTER:])}
	plain := append([]byte(nil), d[:n]...)
	plain[AT_AUTH] = 0
	return tr, plain, true
}

var zeros64 = bytes.Repeat([]byte("0"), 64)

// SignJSON adds "client", "epoch", "counter" and, last, "tag" to the JSON object doc
// (the tag over the document with its 64 digits as zeros).
func SignJSON(key, doc []byte, tr Trailer) ([]byte, error) {
	doc = bytes.TrimSpace(doc)
	if len(doc) < 2 || doc[len(doc)-1] != '}' {
		return nil, errors.New("mpcclient: only a JSON object can carry a tag")
	}
	head := append(append([]byte(nil), doc[:len(doc)-1]...), []byte(fmt.Sprintf(
		`,"client":"%016x","epoch":"%016x","counter":%d,"tag":"`, tr.Client, tr.Epoch, tr.Counter))...)
	full := append(append(append([]byte(nil), head...), zeros64...), '"', '}')
	t := hex.EncodeToString(tag(key, full))
	return append(append(head, t...), '"', '}'), nil
}

var replyTag = regexp.MustCompile(`,"client":"([0-9a-f]{16})","epoch":"([0-9a-f]{16})","counter":([0-9]+),"tag":"([0-9a-f]{64})"}$`)

// VerifyJSON checks a signed JSON reply; it returns its trailer, or ok = false.
func VerifyJSON(key, raw []byte) (Trailer, bool) {
	m := replyTag.FindSubmatchIndex(raw)
	if m == nil {
		return Trailer{}, false
	}
	doc := append(append(append([]byte(nil), raw[:m[8]]...), zeros64...), raw[m[9]:]...)
	want := hex.EncodeToString(tag(key, doc))
	if !hmac.Equal([]byte(want), raw[m[8]:m[9]]) {
		return Trailer{}, false
	}
	cl, err1 := strconv.ParseUint(string(raw[m[2]:m[3]]), 16, 64)
	ep, err2 := strconv.ParseUint(string(raw[m[4]:m[5]]), 16, 64)
	c, err3 := strconv.ParseUint(string(raw[m[6]:m[7]]), 10, 64)
	return Trailer{cl, ep, c}, err1 == nil && err2 == nil && err3 == nil
}

// stripAuth removes the trailing ,"client":..,"tag":"..." members of a verified reply.
func stripAuth(raw []byte) []byte {
	m := replyTag.FindIndex(raw)
	if m == nil {
		return raw
	}
	return append(append([]byte(nil), raw[:m[0]]...), '}')
}
