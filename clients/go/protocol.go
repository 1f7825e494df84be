// Package mpcclient is a client of the solver server's two wire protocols
// (docs/PROTOCOL.md): the compact binary UDP protocol (version 1) and the
// OpEn-compatible JSON protocol over TCP.
//
//	c, err := mpcclient.DialUDP("127.0.0.1:8334", 100*time.Millisecond)
//	info, err := c.Ping()                      // np, nz, ny, nu, name
//	r, err := c.Solve(mpcclient.Request{Parameter: p})   // warm start
//	u0 := r.U0()
//
// Server errors are returned as *ServerError carrying the server's code
// (errors.As(err, &se); se.Code == mpcclient.CodeParameters, ...).
package mpcclient

import (
	"encoding/binary"
	"errors"
	"fmt"
	"math"
	"unicode/utf8"
)

// Protocol constants (docs/PROTOCOL.md section 3).
const (
	Version = 1 // UDP protocol version spoken

	HeaderBytes     = 16
	SolveFixedBytes = 40
	ReplyFixedBytes = 88
	// TrailerFixedBytes is the violation trailer's size before its array.
	TrailerFixedBytes = 32
	// MaxGroups bounds the constraint groups a reply carries.
	MaxGroups       = 16
	PongFixedBytes  = 36
	ErrorFixedBytes = 24
	NameMax         = 64
	MessageMax      = 200
	MaxDatagram     = 65507

	TypeSolve      = 0x01
	TypePing       = 0x02
	TypeSolveReply = 0x81
	TypePong       = 0x82
	TypeError      = 0x8F

	FlagInitialGuess   = 0x0001 // clear: warm start from the previous solution
	FlagMultipliers    = 0x0002
	FlagInitialPenalty = 0x0004
)

// Server error codes (docs/PROTOCOL.md section 1).
const (
	CodeInvalidRequest     = 1000
	CodeUnsupportedVersion = 1001
	CodeInitialGuess       = 1600
	CodeMultipliers        = 1700
	CodeNotFinite          = 1800
	CodeSolveFailed        = 2000
	CodeParameters         = 3003
)

// Magic is the first four bytes of every datagram.
var Magic = [4]byte{'M', 'P', 'C', '1'}

// StatusNames maps the numeric exit status of a UDP reply to its JSON name.
var StatusNames = []string{"Converged", "NotConvergedIterations", "NotConvergedOutOfTime",
	"NotFiniteInput", "NotConvergedNotFiniteComputation", "GuardPreviousPlan", "GuardFallback",
	"NotConvergedInfeasible", "NotConvergedDiverged"}

// StatusName is the name of a numeric exit status ("Unknown(N)" when not defined).
func StatusName(s uint32) string {
	if int(s) < len(StatusNames) {
		return StatusNames[s]
	}
	return fmt.Sprintf("Unknown(%d)", s)
}

// StatusCode is the numeric exit status of a name, or -1.
func StatusCode(name string) int {
	for i, n := range StatusNames {
		if n == name {
			return i
		}
	}
	return -1
}

// ServerError is an error reply of the server (either protocol).
type ServerError struct {
	Code      int    `json:"code"`
	Message   string `json:"message"`
	RequestID uint32 `json:"-"` // UDP only
}

func (e *ServerError) Error() string { return fmt.Sprintf("server error %d: %s", e.Code, e.Message) }

// ErrTimeout is returned when no (matching) reply arrives in time.
var ErrTimeout = errors.New("mpcclient: no reply within the timeout")

// ErrMalformed wraps every decoding failure of a reply.
var ErrMalformed = errors.New("mpcclient: malformed reply")

// ErrNotFinite wraps the refusal of a reply that holds a NaN or an Inf (a
// server's replies carry finite numbers only).
var ErrNotFinite = errors.New("mpcclient: reply holds a non-finite number, refused")

// finite returns an ErrNotFinite naming the first NaN or Inf among the named values.
func finite(named ...any) error {
	for i := 0; i+1 < len(named); i += 2 {
		name := named[i].(string)
		switch v := named[i+1].(type) {
		case float64:
			if math.IsNaN(v) || math.IsInf(v, 0) {
				return fmt.Errorf("%w: %s = %v", ErrNotFinite, name, v)
			}
		case []float64:
			for j, x := range v {
				if math.IsNaN(x) || math.IsInf(x, 0) {
					return fmt.Errorf("%w: %s[%d] = %v", ErrNotFinite, name, j, x)
				}
			}
		}
	}
	return nil
}

func malformed(format string, a ...any) error {
	return fmt.Errorf("%w: %s", ErrMalformed, fmt.Sprintf(format, a...))
}

// Request is one solve request. A nil InitialGuess asks for a warm start
// from the server's previous solution; nil InitialMultipliers and
// InitialPenalty leave them to the solver.
type Request struct {
	Parameter          []float64
	InitialGuess       []float64
	InitialMultipliers []float64
	InitialPenalty     *float64
	// MaxAgeMs (UDP): the longest the request may wait in the server before
	// its solve; 0: the server's --max-queue-ms.
	MaxAgeMs uint32
}

// Result is a solve reply, with OpEn's JSON field names.
type Result struct {
	ExitStatus          string    `json:"exit_status"`
	NumOuterIterations  uint32    `json:"num_outer_iterations"`
	NumInnerIterations  uint32    `json:"num_inner_iterations"`
	LastProblemNormFpr  float64   `json:"last_problem_norm_fpr"`
	DeltaYNormOverC     float64   `json:"delta_y_norm_over_c"`
	F2Norm              float64   `json:"f2_norm"`
	SolveTimeMs         float64   `json:"solve_time_ms"`
	Penalty             float64   `json:"penalty"`
	Solution            []float64 `json:"solution"`
	LagrangeMultipliers []float64 `json:"lagrange_multipliers"`
	Cost                float64   `json:"cost"`
	// MaxViolation is the largest constraint violation, in the constraints' own units.
	MaxViolation float64 `json:"max_violation"`
	// Stationarity and Complementarity are the KKT residuals the solver measured (0: not measured).
	Stationarity    float64 `json:"stationarity"`
	Complementarity float64 `json:"complementarity"`
	// GroupViolations holds each group's largest violation (TCP: by name; UDP: by index, "0", "1", ...).
	GroupViolations map[string]float64 `json:"group_violations"`
	// ConstraintsMet is true when every group is within its tolerance.
	ConstraintsMet bool `json:"constraints_met"`
	// Status is the numeric exit status (section 1).
	Status uint32 `json:"status"`
	// Nu is the number of inputs per stage (UDP replies only; 0 from TCP).
	Nu uint32 `json:"nu,omitempty"`
	// RequestID is the echoed request id (UDP only).
	RequestID uint32 `json:"-"`
}

// U0 is the first input (the first Nu solution values); the whole solution when Nu is unknown.
func (r *Result) U0() []float64 {
	if r.Nu == 0 || int(r.Nu) > len(r.Solution) {
		return r.Solution
	}
	return r.Solution[:r.Nu]
}

// Pong is the reply to a UDP ping: the solver's name and dimensions.
type Pong struct {
	Name      string `json:"name"`
	Np        uint32 `json:"np"`
	Nz        uint32 `json:"nz"`
	Ny        uint32 `json:"ny"`
	Nu        uint32 `json:"nu"`
	RequestID uint32 `json:"-"`
}

var le = binary.LittleEndian

func putHeader(b []byte, kind byte, flags uint16, id uint32) {
	copy(b[0:4], Magic[:])
	b[4] = Version
	b[5] = kind
	le.PutUint16(b[6:], flags)
	le.PutUint32(b[8:], id)
	le.PutUint32(b[12:], 0)
}

// EncodePing is a ping datagram (16 bytes).
func EncodePing(id uint32) []byte {
	b := make([]byte, HeaderBytes)
	putHeader(b, TypePing, 0, id)
	return b
}

// EncodeSolve is a solve-request datagram. Values are sent as given (the
// server rejects NaN and Inf with code 1800).
func EncodeSolve(req Request, id uint32) ([]byte, error) {
	n := len(req.Parameter) + len(req.InitialGuess) + len(req.InitialMultipliers)
	if SolveFixedBytes+8*n > MaxDatagram {
		return nil, fmt.Errorf("mpcclient: request of %d values does not fit one datagram", n)
	}
	var flags uint16
	if req.InitialGuess != nil {
		flags |= FlagInitialGuess
	}
	if req.InitialMultipliers != nil {
		flags |= FlagMultipliers
	}
	penalty := 0.0
	if req.InitialPenalty != nil {
		flags |= FlagInitialPenalty
		penalty = *req.InitialPenalty
	}
	b := make([]byte, SolveFixedBytes+8*n)
	putHeader(b, TypeSolve, flags, id)
	le.PutUint32(b[16:], uint32(len(req.Parameter)))
	le.PutUint32(b[20:], uint32(len(req.InitialGuess)))
	le.PutUint32(b[24:], uint32(len(req.InitialMultipliers)))
	le.PutUint32(b[28:], req.MaxAgeMs)
	le.PutUint64(b[32:], math.Float64bits(penalty))
	off := SolveFixedBytes
	for _, vs := range [][]float64{req.Parameter, req.InitialGuess, req.InitialMultipliers} {
		for _, v := range vs {
			le.PutUint64(b[off:], math.Float64bits(v))
			off += 8
		}
	}
	return b, nil
}

// checkHeader returns the message type of a datagram with a valid header.
func checkHeader(b []byte) (byte, error) {
	if len(b) < HeaderBytes {
		return 0, malformed("datagram of %d bytes, shorter than the header", len(b))
	}
	if [4]byte(b[0:4]) != Magic {
		return 0, malformed("bad magic % x", b[0:4])
	}
	if b[4] != Version {
		return 0, malformed("protocol version %d, expected %d", b[4], Version)
	}
	return b[5], nil
}

// RequestID is the request id of a datagram (0 when it is too short).
func RequestID(b []byte) uint32 {
	if len(b) < 12 {
		return 0
	}
	return le.Uint32(b[8:])
}

// DecodeError decodes an error reply into a *ServerError.
func DecodeError(b []byte) (*ServerError, error) {
	kind, err := checkHeader(b)
	if err != nil {
		return nil, err
	}
	if kind != TypeError || len(b) < ErrorFixedBytes {
		return nil, malformed("not an error reply (type 0x%02x, %d bytes)", kind, len(b))
	}
	n := int(le.Uint16(b[20:]))
	if n > MessageMax || len(b) != ErrorFixedBytes+n {
		return nil, malformed("error reply of %d bytes with a message of %d", len(b), n)
	}
	msg := b[ErrorFixedBytes:]
	if !utf8.Valid(msg) {
		return nil, malformed("error message is not UTF-8")
	}
	return &ServerError{Code: int(le.Uint32(b[16:])), Message: string(msg), RequestID: le.Uint32(b[8:])}, nil
}

// DecodeSolveReply decodes a solve reply; an error reply is returned as a *ServerError.
func DecodeSolveReply(b []byte) (*Result, error) {
	kind, err := checkHeader(b)
	if err != nil {
		return nil, err
	}
	if kind == TypeError {
		se, err := DecodeError(b)
		if err != nil {
			return nil, err
		}
		return nil, se
	}
	if kind != TypeSolveReply || len(b) < ReplyFixedBytes {
		return nil, malformed("not a solve reply (type 0x%02x, %d bytes)", kind, len(b))
	}
	f := func(off int) float64 { return math.Float64frombits(le.Uint64(b[off:])) }
	r := &Result{
		RequestID:          le.Uint32(b[8:]),
		Status:             le.Uint32(b[16:]),
		NumOuterIterations: le.Uint32(b[20:]),
		NumInnerIterations: le.Uint32(b[24:]),
		Nu:                 le.Uint32(b[36:]),
		LastProblemNormFpr: f(40),
		DeltaYNormOverC:    f(48),
		F2Norm:             f(56),
		Cost:               f(64),
		Penalty:            f(72),
		SolveTimeMs:        f(80),
	}
	nz, ny := uint64(le.Uint32(b[28:])), uint64(le.Uint32(b[32:]))
	t := ReplyFixedBytes + 8*(nz+ny)
	if uint64(len(b)) < t+TrailerFixedBytes {
		return nil, malformed("solve reply of %d bytes for nz %d, ny %d", len(b), nz, ny)
	}
	ng, flags := uint64(le.Uint32(b[t:])), le.Uint32(b[t+4:])
	if ng > MaxGroups || flags > 1 || uint64(len(b)) != t+TrailerFixedBytes+8*ng {
		return nil, malformed("solve reply of %d bytes for nz %d, ny %d, %d groups", len(b), nz, ny, ng)
	}
	r.MaxViolation = f(int(t) + 8)
	r.Stationarity = f(int(t) + 16)
	r.Complementarity = f(int(t) + 24)
	r.ConstraintsMet = flags == 1
	r.GroupViolations = make(map[string]float64, ng)
	for i := uint64(0); i < ng; i++ {
		r.GroupViolations[fmt.Sprint(i)] = f(int(t + TrailerFixedBytes + 8*i))
	}
	if uint64(r.Nu) > nz {
		return nil, malformed("nu %d > nz %d", r.Nu, nz)
	}
	r.ExitStatus = StatusName(r.Status)
	r.Solution = make([]float64, nz)
	for i := range r.Solution {
		r.Solution[i] = f(ReplyFixedBytes + 8*i)
	}
	r.LagrangeMultipliers = make([]float64, ny)
	for i := range r.LagrangeMultipliers {
		r.LagrangeMultipliers[i] = f(ReplyFixedBytes + 8*(int(nz)+i))
	}
	gv := make([]float64, ng)
	for i := range gv {
		gv[i] = f(int(t + TrailerFixedBytes + 8*uint64(i)))
	}
	if err := finite("last_problem_norm_fpr", r.LastProblemNormFpr, "delta_y_norm_over_c", r.DeltaYNormOverC,
		"f2_norm", r.F2Norm, "cost", r.Cost, "penalty", r.Penalty, "solve_time_ms", r.SolveTimeMs,
		"solution", r.Solution, "lagrange_multipliers", r.LagrangeMultipliers, "max_violation", r.MaxViolation,
		"stationarity", r.Stationarity, "complementarity", r.Complementarity, "group_violations", gv); err != nil {
		return nil, err
	}
	return r, nil
}

// DecodePong decodes a pong; an error reply is returned as a *ServerError.
func DecodePong(b []byte) (*Pong, error) {
	kind, err := checkHeader(b)
	if err != nil {
		return nil, err
	}
	if kind == TypeError {
		se, err := DecodeError(b)
		if err != nil {
			return nil, err
		}
		return nil, se
	}
	if kind != TypePong || len(b) < PongFixedBytes {
		return nil, malformed("not a pong (type 0x%02x, %d bytes)", kind, len(b))
	}
	n := int(le.Uint16(b[32:]))
	if n > NameMax || len(b) != PongFixedBytes+n {
		return nil, malformed("pong of %d bytes with a name of %d", len(b), n)
	}
	return &Pong{Name: string(b[PongFixedBytes:]), Np: le.Uint32(b[16:]), Nz: le.Uint32(b[20:]),
		Ny: le.Uint32(b[24:]), Nu: le.Uint32(b[28:]), RequestID: le.Uint32(b[8:])}, nil
}
