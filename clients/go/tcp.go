package mpcclient

import (
	"bytes"
	"encoding/json"
	"errors"
	"fmt"
	"io"
	"math"
	"net"
	"os"
	"reflect"
	"strings"
	"time"
)

// TCPClient talks the OpEn-compatible JSON protocol: one request per
// connection, ended by a half-close, the reply read until the server closes.
type TCPClient struct {
	Addr    string        // "127.0.0.1:8333"
	Timeout time.Duration // for the whole exchange
	// MaxReply bounds the reply size (default 16 MiB).
	MaxReply int64
	// Key, when set (32 bytes, the server's --key), signs every request and
	// refuses replies without a valid tag (docs/PROTOCOL.md section 6).
	Key     []byte
	counter counter
}

// NewTCP is a TCP client of addr.
func NewTCP(addr string, timeout time.Duration) *TCPClient {
	if timeout <= 0 {
		timeout = 5 * time.Second
	}
	return &TCPClient{Addr: addr, Timeout: timeout}
}

// RunRequest is the body of {"Run": ...}; nil fields are sent as null.
type RunRequest struct {
	Parameter                  []float64 `json:"parameter"`
	InitialGuess               []float64 `json:"initial_guess"`
	InitialLagrangeMultipliers []float64 `json:"initial_lagrange_multipliers"`
	InitialPenalty             *float64  `json:"initial_penalty"`
}

// Request sends one raw request and returns the raw reply (empty when the server sent none).
func (c *TCPClient) Request(body []byte) ([]byte, error) {
	deadline := time.Now().Add(c.Timeout)
	conn, err := net.DialTimeout("tcp", c.Addr, c.Timeout)
	if err != nil {
		return nil, err
	}
	defer conn.Close()
	if err := conn.SetDeadline(deadline); err != nil {
		return nil, err
	}
	if _, err := conn.Write(body); err != nil {
		return nil, timeoutOr(err)
	}
	if tc, ok := conn.(*net.TCPConn); ok {
		if err := tc.CloseWrite(); err != nil {
			return nil, err
		}
	}
	max := c.MaxReply
	if max <= 0 {
		max = 16 << 20
	}
	raw, err := io.ReadAll(io.LimitReader(conn, max+1))
	if err != nil {
		return nil, timeoutOr(err)
	}
	if int64(len(raw)) > max {
		return nil, fmt.Errorf("mpcclient: reply larger than %d bytes", max)
	}
	return raw, nil
}

func timeoutOr(err error) error {
	if errors.Is(err, os.ErrDeadlineExceeded) {
		return ErrTimeout
	}
	return err
}

// errorReply returns the *ServerError of an error reply, or nil.
func errorReply(raw []byte) *ServerError {
	var e struct {
		Type    string `json:"type"`
		Code    int    `json:"code"`
		Message string `json:"message"`
	}
	if json.Unmarshal(raw, &e) != nil || e.Type != "Error" {
		return nil
	}
	return &ServerError{Code: e.Code, Message: e.Message}
}

// signed sends doc, signed when the client has a key, and returns the reply
// (its tag checked, and its authentication members removed). A signed 1004
// (a new server epoch) is answered by signing again, once.
func (c *TCPClient) signed(doc []byte) ([]byte, error) {
	if c.Key == nil {
		return c.Request(doc)
	}
	if err := checkKey(c.Key); err != nil {
		return nil, err
	}
	raw, err := c.signedOnce(doc)
	if se := errorReply(raw); err == nil && se != nil && se.Code == CodeEpoch {
		raw, err = c.signedOnce(doc)
	}
	return raw, err
}

func (c *TCPClient) signedOnce(doc []byte) ([]byte, error) {
	client, epoch := c.counter.ids()
	cnt := c.counter.next()
	body, err := SignJSON(c.Key, doc, Trailer{client, epoch, cnt})
	if err != nil {
		return nil, err
	}
	raw, err := c.Request(body)
	if err != nil {
		return nil, err
	}
	if got, ok := VerifyJSON(c.Key, raw); ok && got.Counter == cnt && got.Client == client {
		c.counter.learn(got.Epoch)
		return stripAuth(raw), nil
	}
	if se := errorReply(raw); se != nil {
		return nil, &RefusalError{Code: se.Code, Message: se.Message} // anyone can send one
	}
	return nil, ErrAuthentication
}

// Ping sends {"Ping": n} and returns the echoed number.
func (c *TCPClient) Ping(n int32) (int32, error) {
	raw, err := c.signed([]byte(fmt.Sprintf(`{"Ping":%d}`, n)))
	if err != nil {
		return 0, err
	}
	if se := errorReply(raw); se != nil {
		return 0, se
	}
	var p struct {
		Pong *int32 `json:"Pong"`
	}
	if err := json.Unmarshal(raw, &p); err != nil || p.Pong == nil || *p.Pong != n {
		return 0, malformed("ping reply %q to a ping of %d", raw, n)
	}
	return *p.Pong, nil
}

// Run sends {"Run": ...}; a server error is returned as *ServerError.
func (c *TCPClient) Run(req RunRequest) (*Result, error) {
	for name, vs := range map[string][]float64{"parameter": req.Parameter, "initial_guess": req.InitialGuess,
		"initial_lagrange_multipliers": req.InitialLagrangeMultipliers} {
		for i, v := range vs {
			if math.IsNaN(v) || math.IsInf(v, 0) {
				return nil, fmt.Errorf("mpcclient: JSON cannot carry the non-finite %s[%d]", name, i)
			}
		}
	}
	body, err := json.Marshal(map[string]RunRequest{"Run": req})
	if err != nil {
		return nil, err
	}
	raw, err := c.signed(body)
	if err != nil {
		return nil, err
	}
	if len(raw) == 0 {
		return nil, malformed("empty reply")
	}
	if se := errorReply(raw); se != nil {
		return nil, se
	}
	// encoding/json refuses NaN and Infinity tokens and numbers beyond the double range
	var fields map[string]json.RawMessage
	if err := json.Unmarshal(raw, &fields); err != nil {
		return nil, jsonError(raw, err)
	}
	for _, k := range requiredRunFields {
		if v, ok := fields[k]; !ok || string(v) == "null" {
			return nil, malformed("reply without %q", k)
		}
	}
	var r Result
	dec := json.NewDecoder(bytes.NewReader(raw))
	if err := dec.Decode(&r); err != nil {
		return nil, jsonError(raw, err)
	}
	if r.ExitStatus == "" {
		return nil, malformed("reply without exit_status")
	}
	if s := StatusCode(r.ExitStatus); s >= 0 {
		r.Status = uint32(s)
	}
	if r.LagrangeMultipliers == nil {
		r.LagrangeMultipliers = []float64{}
	}
	return &r, nil
}

// jsonError is the error of a reply encoding/json could not read: ErrNotFinite
// for a NaN or Infinity token or a number beyond the double range, else ErrMalformed.
func jsonError(raw []byte, err error) error {
	var se *json.SyntaxError
	if errors.As(err, &se) && se.Offset >= 1 && se.Offset <= int64(len(raw)) {
		rest := bytes.TrimPrefix(raw[se.Offset-1:], []byte("-"))
		for _, tok := range []string{"NaN", "Infinity"} {
			if bytes.HasPrefix(rest, []byte(tok)) {
				return fmt.Errorf("%w: a %s token at byte %d", ErrNotFinite, tok, se.Offset)
			}
		}
	}
	var te *json.UnmarshalTypeError
	if errors.As(err, &te) && strings.HasPrefix(te.Value, "number") && te.Type.Kind() == reflect.Float64 {
		return fmt.Errorf("%w: %s, beyond the double range, for %s", ErrNotFinite, te.Value, te.Field)
	}
	return malformed("%v", err)
}

var requiredRunFields = []string{"exit_status", "num_outer_iterations", "num_inner_iterations",
	"last_problem_norm_fpr", "delta_y_norm_over_c", "f2_norm", "solve_time_ms", "penalty", "solution",
	"lagrange_multipliers", "cost"}

// Solve is Run with a Request (the same fields as the UDP client).
func (c *TCPClient) Solve(req Request) (*Result, error) {
	return c.Run(RunRequest{Parameter: req.Parameter, InitialGuess: req.InitialGuess,
		InitialLagrangeMultipliers: req.InitialMultipliers, InitialPenalty: req.InitialPenalty})
}
